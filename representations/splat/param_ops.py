"""Adding and removing Gaussians while keeping the optimiser consistent.

Convention: Gaussians live in a `torch.nn.ParameterDict` of (N, ...) parameters whose first
dimension indexes the Gaussian; the optimiser (Adam) holds each parameter in a group. Every
operation replaces each parameter by a new one, moves it into the same group, and carries the
Adam moments (exp_avg, exp_avg_sq) and any pending gradient along row by row: copied for kept
rows, zero for new rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from representations.splat.projection import quaternion_to_rotation

RowFn = Callable[[torch.Tensor], torch.Tensor]


def _replace(params: torch.nn.ParameterDict, optimizer: torch.optim.Optimizer | None,
             param_fn: Callable[[str, torch.Tensor], torch.Tensor], state_fn: RowFn,
             names: list[str] | None = None) -> None:
    """params[name] <- param_fn(name, old rows); Adam moments <- state_fn(old moments)."""
    for name in names or list(params.keys()):
        old = params[name]
        new = torch.nn.Parameter(param_fn(name, old.detach()), requires_grad=old.requires_grad)
        if old.grad is not None:  # keep this step's gradient, so the optimiser step that follows still applies
            new.grad = state_fn(old.grad)
        params[name] = new
        if optimizer is None:
            continue
        for group in optimizer.param_groups:
            for index, member in enumerate(group["params"]):
                if member is old:
                    group["params"][index] = new
        state = optimizer.state.pop(old, None)
        if state:
            for key, value in state.items():
                if torch.is_tensor(value) and value.ndim > 0 and value.shape[0] == old.shape[0]:
                    state[key] = state_fn(value)
            optimizer.state[new] = state


def remove(params, optimizer, mask: torch.Tensor) -> None:
    """Drop the Gaussians where `mask (N,)` is true."""
    keep = (~mask).nonzero().squeeze(1)
    _replace(params, optimizer, lambda _, p: p[keep], lambda s: s[keep])


def duplicate(params, optimizer, mask: torch.Tensor) -> None:
    """Append a copy of every Gaussian where `mask (N,)` is true (new moments are zero)."""
    chosen = mask.nonzero().squeeze(1)
    _replace(params, optimizer, lambda _, p: torch.cat([p, p[chosen]]),
             lambda s: torch.cat([s, torch.zeros_like(s[chosen])]))


def split(params, optimizer, mask: torch.Tensor, generator: torch.Generator, scale_divisor: float = 1.6) -> None:
    """Replace every Gaussian where `mask` is true by 2 samples drawn from it, scales / divisor."""
    chosen = mask.nonzero().squeeze(1)
    rest = (~mask).nonzero().squeeze(1)
    scales = params["log_scales"].detach()[chosen].exp()
    rotations = quaternion_to_rotation(params["quats"].detach()[chosen])
    # drawn where the generator lives (the CPU), then moved: one seed splits alike on every device
    noise = torch.randn(2, chosen.numel(), 3, generator=generator, device=generator.device).to(scales.device) * scales
    offsets = torch.einsum("nij,bnj->bni", rotations, noise).reshape(-1, 3)

    def new_rows(name: str, p: torch.Tensor) -> torch.Tensor:
        rows = p[chosen]
        if name == "means":
            rows = (rows[None] + offsets.reshape(2, -1, 3)).reshape(-1, 3)
        elif name == "log_scales":
            rows = (rows - math.log(scale_divisor)).repeat(2, *[1] * (p.ndim - 1))
        else:
            rows = rows.repeat(2, *[1] * (p.ndim - 1))
        return torch.cat([p[rest], rows])

    _replace(params, optimizer, new_rows,
             lambda s: torch.cat([s[rest], torch.zeros_like(s[chosen]).repeat(2, *[1] * (s.ndim - 1))]))


def reset_opacity(params, optimizer, value: float) -> None:
    """Clamp opacities to at most `value` and zero their Adam moments."""
    logit = math.log(value / (1 - value))
    _replace(params, optimizer, lambda _, p: p.clamp_max(logit), torch.zeros_like, names=["opacity_logits"])
