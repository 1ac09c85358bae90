"""EWA projection of 3D Gaussians to screen-space ellipses (gsplat / INRIA constants).

Convention: `viewmat (4, 4)` is world-to-camera in the OpenCV convention (x right, y down, z
forward); `K (3, 3)` holds pixel intrinsics with pixel centres at +0.5, so pixel (row, col) is the
point (col + 0.5, row + 0.5). Quaternions are wxyz (any norm), scales are activated (not log).
A conic (a, b, c) is the inverse 2D covariance [[a, b], [b, c]]; the Mahalanobis term of a pixel
offset (dx, dy) is sigma = 0.5 (a dx² + c dy²) + b dx dy.
Everything here is plain differentiable torch; culled Gaussians get radius 0.
"""

from __future__ import annotations

import torch

EPS2D = 0.3  # screen-space dilation added to the 2D covariance (pixels²)
RADIUS_SIGMAS = 3.33  # box half-size in standard deviations
NEAR_PLANE = 0.01
FAR_PLANE = 1e10
FRUSTUM_MARGIN = 0.3  # clamp x/z, y/z to the frustum plus this fraction of tan(fov / 2)


def quaternion_to_rotation(quats: torch.Tensor) -> torch.Tensor:
    """(N, 4) wxyz quaternions (normalised here) -> (N, 3, 3) rotation matrices."""
    q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(*quats.shape[:-1], 3, 3)


def project_gaussians(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
                      viewmat: torch.Tensor, K: torch.Tensor, width: int, height: int,
                      ) -> dict[str, torch.Tensor]:
    """Project N Gaussians into one camera.

    Returns a dict with means2d (N, 2) pixels, conics (N, 3), depths (N,) camera z,
    radii (N, 2) int32 box half-sizes in pixels (0 where culled: behind the near plane,
    degenerate 2D covariance, or box entirely off-screen).
    """
    rotation, translation = viewmat[:3, :3], viewmat[:3, 3]
    means_cam = means @ rotation.T + translation
    x, y, z = means_cam.unbind(-1)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

    in_front = z > NEAR_PLANE
    # Behind the near plane the Gaussian is culled; a safe z keeps the maths finite there.
    z_safe = torch.where(in_front, z, torch.ones_like(z))
    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos = (width - cx) / fx + FRUSTUM_MARGIN * tan_fovx
    lim_x_neg = cx / fx + FRUSTUM_MARGIN * tan_fovx
    lim_y_pos = (height - cy) / fy + FRUSTUM_MARGIN * tan_fovy
    lim_y_neg = cy / fy + FRUSTUM_MARGIN * tan_fovy
    # The clamp keeps the linearisation sane for Gaussians far outside the view (as gsplat).
    tx = z_safe * torch.minimum(lim_x_pos, torch.maximum(-lim_x_neg, x / z_safe))
    ty = z_safe * torch.minimum(lim_y_pos, torch.maximum(-lim_y_neg, y / z_safe))
    # cov2d = J W R S (J W R S)ᵀ with J the (2, 3) Jacobian of the projection, W the view rotation, R S
    # the Gaussian's rotation times scales: the (N, 2, 3) factor row by row, so no batched 3x3 products
    # (slow on a CPU for N tiny matrices).
    factor = torch.einsum("ij,njk->nik", rotation, quaternion_to_rotation(quats)) * scales[:, None, :]  # W R S
    rows = factor.unbind(1)  # three (N, 3)
    inv_z = 1.0 / z_safe
    j0 = (fx * inv_z)[:, None] * rows[0] - (fx * tx * inv_z**2)[:, None] * rows[2]
    j1 = (fy * inv_z)[:, None] * rows[1] - (fy * ty * inv_z**2)[:, None] * rows[2]
    cov_a, cov_b, cov_c = (j0 * j0).sum(-1) + EPS2D, (j0 * j1).sum(-1), (j1 * j1).sum(-1) + EPS2D
    det = cov_a * cov_c - cov_b * cov_b
    valid = in_front & (det > 0)
    det_safe = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack([cov_c / det_safe, -cov_b / det_safe, cov_a / det_safe], dim=-1)
    means2d = torch.stack([fx * x / z_safe + cx, fy * y / z_safe + cy], dim=-1)

    with torch.no_grad():
        radius = torch.stack([
            torch.ceil(RADIUS_SIGMAS * cov_a.clamp_min(0).sqrt()),
            torch.ceil(RADIUS_SIGMAS * cov_c.clamp_min(0).sqrt()),
        ], dim=-1)
        off_screen = ((means2d[:, 0] + radius[:, 0] <= 0) | (means2d[:, 0] - radius[:, 0] >= width)
                      | (means2d[:, 1] + radius[:, 1] <= 0) | (means2d[:, 1] - radius[:, 1] >= height))
        keep = valid & ~off_screen & (z < FAR_PLANE) & torch.isfinite(radius).all(-1)
        radii = torch.where(keep[:, None], radius, torch.zeros_like(radius)).to(torch.int32)
    return {"means2d": means2d, "conics": conics, "depths": z, "radii": radii}


