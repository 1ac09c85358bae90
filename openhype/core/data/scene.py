"""The one scene type every loader returns.

Convention: a `Frame` (`frame.py`) holds a `representations.base.Camera` (OpenCV camera-to-world, pixel centres at
+0.5) and its split, "train" or "test". Points are world-space `(N, 3)` float32 with colours `(N, 3)`
float32 in [0, 1] (COLMAP points3D, a nerfstudio `ply_file_path`, or synthetic surface samples).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from openhype.core.data.frame import SPLITS, Frame
from openhype.core.data.images import read_rgb
from openhype.core.data.lens import undistort
from representations.base import SceneInit

if TYPE_CHECKING:
    from openhype.core.data.synthetic_info import SyntheticInfo

_BOUNDS_PADDING = 0.05  # share of the extent added on each side of the scene box
_POINT_PERCENTILES = (0.5, 99.5)  # stray sparse points do not stretch the box


@dataclasses.dataclass
class Scene:
    root: Path
    source: str  # "nerfstudio" | "colmap" | "synthetic"
    frames: list[Frame]
    points: np.ndarray | None = None
    colors: np.ndarray | None = None
    synthetic: SyntheticInfo | None = None
    missing: list[str] = dataclasses.field(default_factory=list)  # listed frames skipped for want of an image
    downscale_factor: int = 1  # the images read are the capture's downscaled this many times (images_N)

    def split(self, name: str) -> list[Frame]:
        """The frames of split `name` ("train" or "test"), in file order."""
        if name not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {name!r}")
        return [frame for frame in self.frames if frame.split == name]

    def frame(self, name: str) -> Frame:
        for frame in self.frames:
            if frame.name == name:
                return frame
        raise KeyError(f"no frame named {name!r}")

    def load_image(self, frame: Frame) -> np.ndarray:
        """(H, W, 3) uint8 RGB of `frame` as its (pinhole) camera sees it, undistorted where its lens has
        distortion; `InputError` naming the file if missing, corrupt or of the wrong size."""
        image = read_rgb(frame.image_path, frame.camera.width, frame.camera.height, frame.resized_from)
        return image if frame.lens is None else undistort(image, frame.lens)

    def scene_init(self) -> SceneInit:
        """Scene box over the camera centres and the (robust extent of the) points, padded; with the
        points and colours when there are any."""
        centres = np.stack([frame.camera.camera_to_world[:3, 3].numpy() for frame in self.frames])
        extent = [centres]
        if self.points is not None and len(self.points):
            low, high = np.percentile(self.points, _POINT_PERCENTILES, axis=0)
            extent += [low[None], high[None]]
        stacked = np.concatenate(extent).astype(np.float64)
        low, high = stacked.min(axis=0), stacked.max(axis=0)
        pad = _BOUNDS_PADDING * np.maximum(high - low, 1e-3)
        points = None if self.points is None else torch.as_tensor(self.points, dtype=torch.float32)
        colors = None if self.colors is None else torch.as_tensor(self.colors, dtype=torch.float32)
        return SceneInit(torch.as_tensor(low - pad, dtype=torch.float32),
                         torch.as_tensor(high + pad, dtype=torch.float32), points, colors)
