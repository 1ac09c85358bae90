"""What a field loss does with disagreeing targets: the point that minimises its mean over several targets.

Convention: targets are tangent vectors at the origin `(K, D)` (one per view that sees the same 3D point),
a loss is per pair `(..., D), (..., D) -> (...)` as in `hyperbolic.losses`. A field trained on many views
converges, per Gaussian or per point, to such a minimiser; a loss that averages lands near the targets'
mean direction, one that does not lands on a single view's target.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from hyperbolic import lorentz

PairLoss = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def noisy_boundary_targets(direction: torch.Tensor, count: int, angle: float,
                           generator: torch.Generator) -> torch.Tensor:
    """(count, D) tangent vectors at the boundary radius whose directions scatter around `direction` (D,):
    Gaussian noise orthogonal to it, scaled so the mean angle to `direction` is about `angle` (radians)."""
    unit = direction / direction.norm()
    dimension = unit.shape[0]
    noise = torch.randn(count, dimension, generator=generator, dtype=unit.dtype)
    noise = noise - (noise @ unit)[:, None] * unit  # orthogonal to the true direction
    # |noise| over D - 1 dimensions is about sqrt(D - 1) sigma; tan(angle) = sigma sqrt(D - 1)
    noise = noise * (math.tan(angle) / math.sqrt(dimension - 1))
    return lorentz.to_boundary(unit + noise)


def consensus(loss: PairLoss, targets: torch.Tensor, steps: int = 2000, lr: float = 0.05,
              start: torch.Tensor | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
    """(D,) where Adam takes a point when each step sees ONE target drawn at random, as a field's point
    sees one train view per step (so the expected loss is mean_k loss(x, targets[k])). It starts at
    `start` (default: the targets' mean direction at the boundary, the average an ideal field would keep)."""
    if start is None:
        start = lorentz.to_boundary(torch.nn.functional.normalize(targets, dim=-1).mean(0))
    generator = generator if generator is not None else torch.Generator().manual_seed(0)
    point = start.clone().requires_grad_(True)
    optimiser = torch.optim.Adam([point], lr=lr)
    for _ in range(steps):
        target = targets[int(torch.randint(len(targets), (1,), generator=generator))]
        optimiser.zero_grad()
        loss(point, target).backward()
        optimiser.step()
    return point.detach()


def angle_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angle in radians between vectors (..., D) and (..., D) -> (...)."""
    cosine = (torch.nn.functional.normalize(a, dim=-1) * torch.nn.functional.normalize(b, dim=-1)).sum(-1)
    return torch.acos(cosine.clamp(-1.0, 1.0))
