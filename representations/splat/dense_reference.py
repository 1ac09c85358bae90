"""An independent dense reference rasteriser for tests and benchmarks (slow; tiny images only).

Every Gaussian is evaluated at every pixel, Gaussians are sorted by camera depth, and the
compositing is a plain cumulative product over that order, with the reference rasterisers' constants
(DESIGN.md, "Facts of the reference rasterisers": eps2d 0.3, near plane 0.01, frustum clamp margin 0.3,
alpha = min(0.99, ...), skip alpha < 1/255, stop before transmittance <= 1e-4). It shares no
code with the rest of `representations.splat`, so agreement is evidence that both are right.
Conventions: OpenCV camera, world-to-camera `viewmat (4, 4)`, `K (3, 3)`, pixel centres at +0.5,
quaternions wxyz, activated scales and opacities.
"""

from __future__ import annotations

import torch


def _rotation(quats: torch.Tensor) -> torch.Tensor:
    # Via the Hamilton product form R = (w² - |v|²) I + 2 v vᵀ + 2 w [v]x.
    q = quats / torch.linalg.vector_norm(quats, dim=-1, keepdim=True)
    w, v = q[:, :1], q[:, 1:]
    eye = torch.eye(3, dtype=q.dtype).expand(q.shape[0], 3, 3)
    cross = torch.zeros(q.shape[0], 3, 3, dtype=q.dtype)
    cross[:, 0, 1], cross[:, 0, 2] = -v[:, 2], v[:, 1]
    cross[:, 1, 0], cross[:, 1, 2] = v[:, 2], -v[:, 0]
    cross[:, 2, 0], cross[:, 2, 1] = -v[:, 1], v[:, 0]
    return ((w * w - (v * v).sum(-1, keepdim=True))[..., None] * eye
            + 2 * v[:, :, None] * v[:, None, :] + 2 * w[..., None] * cross)


def dense_rasterize(means, quats, scales, opacities, colors, viewmat, K, width, height, rows=None):
    """-> image (H, W, C), alpha (H, W), accumulated depth (H, W); `rows=(first, stop)` renders
    only that band of pixel rows (leading size stop - first), to bound memory on big images."""
    dtype = means.dtype
    cam = torch.einsum("ij,nj->ni", viewmat[:3, :3], means) + viewmat[:3, 3]
    rot = _rotation(quats)
    cov_world = torch.einsum("nij,nj,nkj->nik", rot, scales * scales, rot)
    cov_cam = torch.einsum("ij,njk,lk->nil", viewmat[:3, :3], cov_world, viewmat[:3, :3])
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    valid = cam[:, 2] > 0.01
    z = torch.where(valid, cam[:, 2], torch.ones_like(cam[:, 2]))
    tanx, tany = width / (2 * fx), height / (2 * fy)
    u = (cam[:, 0] / z).clamp(-(cx / fx + 0.3 * tanx), (width - cx) / fx + 0.3 * tanx) * z
    v = (cam[:, 1] / z).clamp(-(cy / fy + 0.3 * tany), (height - cy) / fy + 0.3 * tany) * z
    jac = torch.zeros(means.shape[0], 2, 3, dtype=dtype)
    jac[:, 0, 0] = fx / z
    jac[:, 0, 2] = -fx * u / (z * z)
    jac[:, 1, 1] = fy / z
    jac[:, 1, 2] = -fy * v / (z * z)
    cov2 = jac @ cov_cam @ jac.transpose(1, 2) + 0.3 * torch.eye(2, dtype=dtype)
    det = torch.linalg.det(cov2)
    valid = valid & (det > 0)
    inv = torch.linalg.inv(torch.where(valid[:, None, None], cov2, torch.eye(2, dtype=dtype)))
    centre = torch.stack([fx * cam[:, 0] / z + cx, fy * cam[:, 1] / z + cy], -1)

    first, stop = rows if rows is not None else (0, height)
    band = stop - first
    ys, xs = torch.meshgrid(torch.arange(first, stop, dtype=dtype), torch.arange(width, dtype=dtype), indexing="ij")
    pixel = torch.stack([xs.reshape(-1) + 0.5, ys.reshape(-1) + 0.5], -1)  # (P, 2)
    d = pixel[:, None, :] - centre[None]  # (P, N, 2)
    maha = 0.5 * torch.einsum("pni,nij,pnj->pn", d, inv, d)
    alpha = torch.clamp(opacities[None] * torch.exp(-maha), max=0.99)
    alpha = torch.where(valid[None] & (maha >= 0) & (alpha >= 1 / 255), alpha, torch.zeros_like(alpha))

    order = torch.argsort(cam[:, 2].detach(), stable=True)
    alpha = alpha[:, order]
    channels = torch.cat([colors, cam[:, 2:3]], -1)[order]
    after = torch.cumprod(1 - alpha, dim=1)
    alpha = torch.where(after > 1e-4, alpha, torch.zeros_like(alpha))
    keep = 1 - alpha
    before = torch.cat([torch.ones_like(keep[:, :1]), torch.cumprod(keep, dim=1)[:, :-1]], 1)
    weights = alpha * before
    out = weights @ channels
    final_alpha = 1 - torch.prod(keep, dim=1)
    return (out[:, :-1].reshape(band, width, -1), final_alpha.reshape(band, width),
            out[:, -1].reshape(band, width))
