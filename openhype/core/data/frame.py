"""One posed image of a scene: its name, image file, camera, split and lens.

Convention: `camera` is a `representations.base.Camera` (OpenCV camera-to-world, pixel centres at +0.5), the
pinhole camera every stage uses; `split` is one of `SPLITS`; `lens` is the captured image's lens
(`openhype.core.data.lens`) when it has distortion, None when the image is already the pinhole camera's;
`resized_from` is the stored image's (width, height) when it is resized on read to the lens's size (a downscale
factor without nerfstudio's `images_N` folder), None when it is read at its stored size.
Its own module, so that the scene and the synthetic annotations, which both name frames, need not import each
other.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from openhype.core.data.lens import Lens
from representations.base import Camera

SPLITS = ("train", "test")


@dataclasses.dataclass(frozen=True)
class Frame:
    name: str
    image_path: Path
    camera: Camera
    split: str
    lens: Lens | None = None
    resized_from: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"frame {self.name}: split must be one of {SPLITS}, got {self.split!r}")
