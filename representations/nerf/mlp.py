"""Small networks of the NeRF: an MLP, the density activation and a direction encoding.

Convention: every module maps `(N, in_dim) -> (N, out_dim)`; directions are unit vectors `(N, 3)`.
"""

from __future__ import annotations

import torch


class MLP(torch.nn.Sequential):
    """`hidden_layers` ReLU layers of width `hidden_dim`, then a linear output layer."""

    def __init__(self, in_dim: int, hidden_dim: int, hidden_layers: int, out_dim: int):
        layers: list[torch.nn.Module] = []
        width = in_dim
        for _ in range(hidden_layers):
            layers += [torch.nn.Linear(width, hidden_dim), torch.nn.ReLU()]
            width = hidden_dim
        layers.append(torch.nn.Linear(width, out_dim))
        super().__init__(*layers)
        self.in_dim, self.out_dim = in_dim, out_dim


class _TruncExp(torch.autograd.Function):
    """exp with its gradient clamped at exp(15): the density activation of Instant-NGP, which keeps
    a few huge densities from producing huge gradients."""

    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return torch.exp(x)

    @staticmethod
    def backward(ctx, grad_output):
        (x,) = ctx.saved_tensors
        return grad_output * torch.exp(x.clamp(max=15.0))


def trunc_exp(x: torch.Tensor) -> torch.Tensor:
    """(N,) raw density -> (N,) density >= 0; exp, with the input clamped to keep it finite."""
    return _TruncExp.apply(x.clamp(max=30.0))


def spherical_harmonics_dim(degree: int) -> int:
    return degree * degree


def spherical_harmonics(directions: torch.Tensor, degree: int = 4) -> torch.Tensor:
    """directions (N, 3) unit -> (N, degree^2) real spherical harmonics up to `degree` - 1 (1..4)."""
    if not 1 <= degree <= 4:
        raise ValueError(f"spherical harmonics degree must be 1..4, got {degree}")
    x, y, z = directions.unbind(-1)
    out = [torch.full_like(x, 0.28209479177387814)]
    if degree > 1:
        out += [-0.48860251190291987 * y, 0.48860251190291987 * z, -0.48860251190291987 * x]
    if degree > 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [1.0925484305920792 * x * y, -1.0925484305920792 * y * z,
                0.94617469575755997 * zz - 0.31539156525251999,
                -1.0925484305920792 * x * z, 0.54627421529603959 * (xx - yy)]
    if degree > 3:
        out += [0.59004358992664352 * y * (-3.0 * xx + yy), 2.8906114426405538 * x * y * z,
                0.45704579946446572 * y * (1.0 - 5.0 * zz),
                0.3731763325901154 * z * (5.0 * zz - 3.0),
                0.45704579946446572 * x * (1.0 - 5.0 * zz),
                1.4453057213202769 * z * (xx - yy), 0.59004358992664352 * x * (-xx + 3.0 * yy)]
    return torch.stack(out, dim=-1)
