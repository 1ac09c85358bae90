"""Real spherical harmonics up to degree 3: the one basis of every field's view-dependent colour.

Convention: `degree` is the SH degree (the highest band), 0..3, so an expansion has K = (degree + 1)²
bases in the INRIA order (band by band); directions `(N, 3)` need not be unit (normalised here).
The splat's colour is clamp(SH(dir) + 0.5, min=0) with coefficients `(N, K, 3)` (INRIA 3DGS, gsplat);
the NeRF feeds the basis values of the ray direction to its colour network (nerfstudio's encoding).
"""

from __future__ import annotations

import torch

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
         0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def num_sh_bases(degree: int) -> int:
    """Number of bases K of an SH expansion of `degree` (0..3)."""
    if not 0 <= degree <= 3:
        raise ValueError(f"SH degree must be in 0..3, got {degree}")
    return (degree + 1) ** 2


def sh_basis(directions: torch.Tensor, degree: int) -> torch.Tensor:
    """(N, 3) directions -> (N, K) basis values."""
    d = directions / directions.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z = d.unbind(-1)
    bases = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        bases += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        bases += [SH_C2[0] * xy, SH_C2[1] * yz, SH_C2[2] * (2 * zz - xx - yy), SH_C2[3] * xz,
                  SH_C2[4] * (xx - yy)]
    if degree >= 3:
        bases += [SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * xy * z, SH_C3[2] * y * (4 * zz - xx - yy),
                  SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy), SH_C3[4] * x * (4 * zz - xx - yy),
                  SH_C3[5] * z * (xx - yy), SH_C3[6] * x * (xx - 3 * yy)]
    return torch.stack(bases, dim=-1)


def sh_to_rgb(coefficients: torch.Tensor, directions: torch.Tensor, degree: int) -> torch.Tensor:
    """(N, K, 3) coefficients (K >= bases of `degree`), (N, 3) directions -> (N, 3) colour >= 0."""
    k = num_sh_bases(degree)
    if coefficients.shape[-2] < k:
        raise ValueError(f"need {k} SH bases for degree {degree}, got {coefficients.shape[-2]}")
    basis = sh_basis(directions, degree)
    return torch.clamp_min(_Contract.apply(basis, coefficients[:, :k]) + 0.5, 0.0)


class _Contract(torch.autograd.Function):
    """basis (N, K), coefficients (N, K, C) -> (N, C) per-row sums of basis x coefficients.

    einsum does the same with batched products forward and backward; its backward's (K, 1) x (1, C)
    outer products were the slow part on a CPU (11.4 vs 6.2 ms forward + backward at 61k Gaussians),
    so the coefficients' gradient is one broadcast product here.
    """

    @staticmethod
    def forward(ctx, basis: torch.Tensor, coefficients: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(basis, coefficients)
        return torch.bmm(basis[:, None, :], coefficients)[:, 0]

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        basis, coefficients = ctx.saved_tensors
        grad_basis = torch.bmm(coefficients, grad[:, :, None])[:, :, 0] if ctx.needs_input_grad[0] else None
        grad_coefficients = basis[:, :, None] * grad[:, None, :] if ctx.needs_input_grad[1] else None
        return grad_basis, grad_coefficients


def rgb_to_sh0(rgb: torch.Tensor) -> torch.Tensor:
    """(N, 3) colour in [0, 1] -> (N, 3) DC coefficients."""
    return (rgb - 0.5) / SH_C0


def sh0_to_rgb(sh0: torch.Tensor) -> torch.Tensor:
    """(N, 3) DC coefficients -> (N, 3) view-independent colour, clamped to [0, 1] (`rgb_to_sh0` inverted)."""
    return (0.5 + SH_C0 * sh0).clamp(0.0, 1.0)


def sh_rotation(rotation: torch.Tensor, degree: int) -> torch.Tensor:
    """(K, K) M with sh_basis(R d) = sh_basis(d) M for every direction d, R the (3, 3) `rotation`: coefficients
    c (K, C) of a colour seen along directions R d are M c along d (a rotated splat keeps its view-dependent
    colour). Each band is closed under rotation, so M is exact; it is fitted in float64 on 256 directions."""
    generator = torch.Generator().manual_seed(0)
    directions = torch.randn(256, 3, generator=generator, dtype=torch.float64)
    rotated = directions @ rotation.to(torch.float64).T
    return torch.linalg.lstsq(sh_basis(directions, degree), sh_basis(rotated, degree)).solution
