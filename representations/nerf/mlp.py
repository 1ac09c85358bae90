"""Small networks of the NeRF: an MLP and the density activation (directions: `representations.sh`).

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
