"""One posed image of a scene: its name, image file, camera and split.

Convention: `camera` is a `representations.base.Camera` (OpenCV camera-to-world, pixel centres at +0.5);
`split` is one of `SPLITS`. Its own module, so that the scene and the synthetic annotations, which both name
frames, need not import each other.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from representations.base import Camera

SPLITS = ("train", "test")


@dataclasses.dataclass(frozen=True)
class Frame:
    name: str
    image_path: Path
    camera: Camera
    split: str

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"frame {self.name}: split must be one of {SPLITS}, got {self.split!r}")
