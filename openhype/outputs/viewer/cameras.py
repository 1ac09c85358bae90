"""Poses between viser and the project's `Camera`.

Convention: viser's camera and frustum poses are OpenCV too (look along +z, image y down): `wxyz` is the
rotation R_world_camera as a unit quaternion (w, x, y, z) and `position` the camera centre, so a
`Camera`'s camera-to-world (4, 4) is [R | position]. A browser camera has a vertical field of view and an
aspect (width / height); rendered at `width` pixels it becomes a pinhole `Camera` with square pixels and
the principal point at the image centre. Screen positions are viser's: (0, 0) top left, (1, 1) bottom
right.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from representations.base import Camera


def pose_of(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(wxyz (4,), position (3,)) of a camera's camera-to-world."""
    c2w = camera.camera_to_world.double().numpy()
    x, y, z, w = Rotation.from_matrix(c2w[:3, :3]).as_quat()
    return np.array([w, x, y, z]), c2w[:3, 3].copy()


def camera_to_world(wxyz: np.ndarray, position: np.ndarray) -> torch.Tensor:
    """(4, 4) float32 camera-to-world of a viser pose."""
    w, x, y, z = (float(v) for v in wxyz)
    c2w = np.eye(4)
    c2w[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    c2w[:3, 3] = np.asarray(position, dtype=np.float64)
    return torch.as_tensor(c2w, dtype=torch.float32)


def vertical_fov(camera: Camera) -> float:
    """Vertical field of view of a camera, radians."""
    return 2.0 * math.atan(camera.height / (2.0 * camera.fy))


def browser_camera(wxyz: np.ndarray, position: np.ndarray, fov: float, aspect: float, width: int) -> Camera:
    """The `Camera` of a browser view (vertical `fov` radians, `aspect` = width / height) `width` pixels wide."""
    aspect = aspect if math.isfinite(aspect) and aspect > 0 else 4.0 / 3.0
    height = max(1, round(width / aspect))
    focal = height / (2.0 * math.tan(fov / 2.0))
    return Camera(focal, focal, width / 2.0, height / 2.0, width, height, camera_to_world(wxyz, position))


def pixel_at(camera: Camera, screen: tuple[float, float]) -> tuple[int, int]:
    """(column, row) of a screen position in [0, 1]^2 on `camera`'s image, clamped inside it."""
    column = min(camera.width - 1, max(0, int(screen[0] * camera.width)))
    row = min(camera.height - 1, max(0, int(screen[1] * camera.height)))
    return column, row


def up_direction(cameras: list[Camera]) -> np.ndarray:
    """(3,) unit "up" of a scene: the mean of its cameras' up vectors (-y in OpenCV), +z when they cancel."""
    ups = np.stack([-camera.camera_to_world[:3, 1].double().numpy() for camera in cameras])
    mean = ups.mean(axis=0)
    norm = np.linalg.norm(mean)
    return mean / norm if norm > 1e-6 else np.array([0.0, 0.0, 1.0])


def look_at_point(camera: Camera, centre: np.ndarray) -> np.ndarray:
    """(3,) the point on `camera`'s optical axis nearest to `centre` (at least a little in front of it)."""
    c2w = camera.camera_to_world.double().numpy()
    forward, origin = c2w[:3, 2], c2w[:3, 3]
    distance = max(0.1, float((np.asarray(centre) - origin) @ forward))
    return origin + distance * forward
