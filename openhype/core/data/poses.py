"""Pose checks and conventions shared by the loaders.

Convention: the project's cameras are OpenCV camera-to-world (x right, y down, z forward). nerfstudio
stores OpenGL camera-to-world (x right, y up, z backward): the two differ by flipping the camera's y
and z axes, `c2w_opencv = c2w_opengl @ diag(1, -1, -1, 1)`.
"""

from __future__ import annotations

import numpy as np

from openhype.core.errors import InputError

OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
RIGID_TOLERANCE = 1e-4


def check_rigid(matrix: np.ndarray, where: str) -> np.ndarray:
    """Return `matrix` as a (4, 4) float64 rigid transform, or raise `InputError` naming `where`.

    Accepts (4, 4) or (3, 4); rigid means finite, an orthonormal rotation with determinant +1 (to
    `RIGID_TOLERANCE`) and a last row of (0, 0, 0, 1)."""
    try:
        array = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: the pose is not a numeric matrix") from None
    if array.shape == (3, 4):
        array = np.concatenate([array, [[0.0, 0.0, 0.0, 1.0]]])
    if array.shape != (4, 4):
        raise InputError(f"{where}: the pose must be a 4x4 matrix, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise InputError(f"{where}: the pose has non-finite entries")
    if np.abs(array[3] - [0.0, 0.0, 0.0, 1.0]).max() > RIGID_TOLERANCE:
        raise InputError(f"{where}: the pose's last row is not (0, 0, 0, 1)")
    rotation = array[:3, :3]
    orthonormal_error = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if orthonormal_error > RIGID_TOLERANCE or np.linalg.det(rotation) < 0:
        raise InputError(f"{where}: the pose is not rigid (rotation part is not orthonormal with "
                         f"determinant +1; max |R^T R - I| = {orthonormal_error:.3g})")
    return array


def opengl_to_opencv(c2w_opengl: np.ndarray) -> np.ndarray:
    """(4, 4) OpenCV camera-to-world from an OpenGL one."""
    return c2w_opengl @ OPENGL_TO_OPENCV
