"""Lorentz-model (hyperboloid) geometry, in the convention of meru's `lorentz.py`.

Convention for every function:
- Curvature is `-c` with `c > 0` (keyword `c`, default 1.0).
- A point on the hyperboloid is given by its D space components `x (..., D)`; the time component
  `x_t = sqrt(1/c + |x|^2)` is derived, never stored. The origin is `x = 0`.
- Tangent vectors live in the tangent space at the origin: `v (..., D)`.
- Any leading batch shape is allowed; the last dimension is the feature dimension.

The boundary: `expmap0` clamps `sqrt(c) |v|` at `BOUNDARY_RADIUS = asinh(2^15)`, so no point lies
farther than `BOUNDARY_RADIUS / sqrt(c)` from the origin. This clamp is the paper's "boundary orbit";
there is no other boundary (authors' release).

Precision: near the boundary the space components reach sinh(11.09) ~ 3.3e4, and a distance computed
from the Lorentz inner product cancels terms of ~1e9 (all digits of float32 are lost). Distances and
angles are therefore computed from differences of points (never from the raw inner product) and in
float64, then cast back to the input dtype. The release uses `acosh(-c<x,y>)` directly; the value is the
same, only better conditioned.
"""

from __future__ import annotations

import math

import torch

# asinh(2^15) ~ 11.0904: the clamp of sqrt(c)|v| in expmap0 (the authors' release).
BOUNDARY_RADIUS = math.asinh(2.0**15)

# Radius step of the query-time geodesic sampling: GEODESIC_SPAN / steps (slightly above the boundary
# radius so that the outermost sample is clamped onto the boundary; authors' release).
GEODESIC_SPAN = 11.1

_EPS = 1e-8


def safe_norm(x: torch.Tensor) -> torch.Tensor:
    """|x| over the last dimension, keepdim: (..., D) -> (..., 1); finite gradient at x = 0."""
    return x.pow(2).sum(-1, keepdim=True).clamp_min(1e-30).sqrt()


def _precise(x: torch.Tensor) -> torch.Tensor:
    return x.double() if x.dtype in (torch.float16, torch.bfloat16, torch.float32) else x


def time_component(x: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """x_t = sqrt(1/c + |x|^2).  x (..., D) -> (...)."""
    return torch.sqrt(1.0 / c + x.pow(2).sum(-1))


def expmap0(v: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Exponential map at the origin.  v (..., D) tangent -> (..., D) space components.

    sqrt(c)|v| is clamped to [1e-8, BOUNDARY_RADIUS] inside sinh: beyond the boundary the point stays
    on the boundary (in v's direction).
    """
    rc_norm = math.sqrt(c) * safe_norm(v)
    return torch.sinh(rc_norm.clamp(_EPS, BOUNDARY_RADIUS)) * v / rc_norm.clamp_min(_EPS)


def logmap0(x: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Logarithmic map at the origin.  x (..., D) -> (..., D) tangent vector.

    |log0(x)| = dist0(x); computed as asinh(sqrt(c)|x|), which equals the release's
    acosh(sqrt(c) x_t) without its cancellation near the origin.
    """
    rc_norm = math.sqrt(c) * safe_norm(x)
    return torch.asinh(rc_norm) * x / rc_norm.clamp_min(_EPS)


def inner(x: torch.Tensor, y: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Lorentz inner product <x, y>_L = x.y - x_t y_t.  x, y (..., D) -> (...).

    Ill-conditioned near the boundary in float32; `dist` does not use it.
    """
    return (x * y).sum(-1) - time_component(x, c=c) * time_component(y, c=c)


def _gap_terms(x: torch.Tensor, y: torch.Tensor, c: float, pairwise: bool):
    """|x - y|_L^2 >= 0 and y_t - x_t without the cancellation of the raw inner product.

    Elementwise: x, y (..., D) broadcast -> (...). Pairwise: x (..., N, D), y (..., M, D) -> (..., N, M),
    through one matrix product (no (N, M, D) intermediate). Also returns x_t and y_t.
    """
    x_sq, y_sq = x.pow(2).sum(-1), y.pow(2).sum(-1)
    if pairwise:
        x_sq, y_sq = x_sq.unsqueeze(-1), y_sq.unsqueeze(-2)
        squared_difference = (x_sq + y_sq - 2.0 * x @ y.transpose(-1, -2)).clamp_min(0.0)
    else:
        squared_difference = (x - y).pow(2).sum(-1)
    x_t, y_t = torch.sqrt(1.0 / c + x_sq), torch.sqrt(1.0 / c + y_sq)
    time_gap = (y_sq - x_sq) / (x_t + y_t)  # y_t - x_t = (|y|^2 - |x|^2) / (x_t + y_t)
    gap = (squared_difference - time_gap.pow(2)).clamp_min(0.0)
    return gap, time_gap, x_t, y_t


def _distance_from_gap(gap: torch.Tensor, c: float) -> torch.Tensor:
    # acosh(1 + c gap / 2) = 2 asinh(sqrt(c gap) / 2), exact for hyperboloid points
    return 2.0 * torch.asinh(torch.sqrt((c * gap).clamp_min(1e-30)) / 2.0) / math.sqrt(c)


def dist(x: torch.Tensor, y: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Geodesic distance.  x, y (..., D) (broadcasting) -> (...).

    d = acosh(-c<x,y>_L)/sqrt(c) = 2 asinh(sqrt(c |x-y|_L^2) / 2) / sqrt(c), evaluated in float64.
    """
    dtype = torch.promote_types(x.dtype, y.dtype)
    gap = _gap_terms(_precise(x), _precise(y), c, pairwise=False)[0]
    return _distance_from_gap(gap, c).to(dtype)


def pairwise_dist(x: torch.Tensor, y: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """All distances.  x (..., N, D), y (..., M, D) -> (..., N, M).

    Uses a matrix product: in float64 the absolute error of |x - y|_L^2 is ~1e-16 |x|^2, so a distance
    between two boundary points that nearly coincide is resolved to ~1e-3 (use `dist` for such pairs).
    """
    dtype = torch.promote_types(x.dtype, y.dtype)
    gap = _gap_terms(_precise(x), _precise(y), c, pairwise=True)[0]
    return _distance_from_gap(gap, c).to(dtype)


def dist0(x: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Distance to the origin, asinh(sqrt(c)|x|)/sqrt(c).  x (..., D) -> (...)."""
    return torch.asinh(math.sqrt(c) * safe_norm(x).squeeze(-1)) / math.sqrt(c)


def _angle_from_terms(x: torch.Tensor, gap, time_gap, x_t, c: float, pairwise: bool) -> torch.Tensor:
    numerator = time_gap - 0.5 * c * gap * x_t  # = y_t + C x_t
    sinh_term = torch.sqrt((c * gap * (1.0 + 0.25 * c * gap)).clamp_min(_EPS))  # = sqrt(C^2 - 1)
    x_norm = safe_norm(x) if pairwise else safe_norm(x).squeeze(-1)
    cosine = numerator / (x_norm * sinh_term + _EPS)
    return torch.acos(cosine.clamp(-1.0 + _EPS, 1.0 - _EPS))


def exterior_angle(parent: torch.Tensor, child: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Exterior angle at `parent` in the triangle O-parent-child, in [0, pi].  (..., D) -> (...).

    It is the angle between the outward radial direction at the parent and the geodesic from the
    parent to the child: ~0 when the child lies on the parent's ray, farther from the origin.
    With C = c<x,y>_L: cos(theta) = (y_t + C x_t) / (|x| sqrt(C^2 - 1)) (meru's `oxy_angle`). Here
    C = -(1 + c|x-y|_L^2 / 2) and y_t - x_t come from differences, in float64.
    """
    dtype = torch.promote_types(parent.dtype, child.dtype)
    x, y = _precise(parent), _precise(child)
    gap, time_gap, x_t, _ = _gap_terms(x, y, c, pairwise=False)
    return _angle_from_terms(x, gap, time_gap, x_t, c, pairwise=False).to(dtype)


def pairwise_exterior_angle(parents: torch.Tensor, children: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Angles at every parent toward every child.  parents (..., N, D), children (..., M, D) -> (..., N, M)."""
    dtype = torch.promote_types(parents.dtype, children.dtype)
    x, y = _precise(parents), _precise(children)
    gap, time_gap, x_t, _ = _gap_terms(x, y, c, pairwise=True)
    return _angle_from_terms(x, gap, time_gap, x_t, c, pairwise=True).to(dtype)


def to_boundary(v: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """A tangent vector pushed along its ray to the boundary radius.  (..., D) -> (..., D).

    The extrapolated supervision target of the paper; the zero vector has no direction and stays 0.
    """
    return (BOUNDARY_RADIUS / math.sqrt(c)) * v / safe_norm(v).clamp_min(_EPS)


def geodesic_to_origin(x: torch.Tensor, steps: int, *, c: float = 1.0) -> torch.Tensor:
    """`steps` points on the geodesic through x, from its boundary point to near the origin.

    x (..., D) -> (..., steps, D), boundary first. Radii are k * GEODESIC_SPAN / (steps sqrt(c)) for
    k = steps..1 along x's direction; the first radius at or beyond dist0(x) is replaced by x itself;
    radii beyond x extrapolate outward and the outermost is clamped onto the boundary. The origin is not
    a sample. Computed in float64 (authors' release), returned in x's dtype.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    tangent = logmap0(_precise(x), c=c)
    distance = safe_norm(tangent)  # (..., 1)
    step = GEODESIC_SPAN / (steps * math.sqrt(c))
    radii = step * torch.arange(1, steps + 1, dtype=tangent.dtype, device=x.device)  # (steps,)
    samples = (radii / distance).unsqueeze(-1) * tangent.unsqueeze(-2)  # (..., steps, D)
    # the first radius reaching x is x itself, so x's own level is always sampled exactly
    reaches = radii >= distance  # (..., steps)
    first = reaches & (reaches.cumsum(-1) == 1)
    samples = torch.where(first.unsqueeze(-1), tangent.unsqueeze(-2), samples)
    return expmap0(samples.flip(-2), c=c).to(x.dtype)


def to_poincare(x: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Hyperboloid point -> the unit Poincare ball.  x (..., D) -> (..., D) with |p| < 1.

    The ball of radius 1/sqrt(c) is x / (1 + sqrt(c) x_t); scaled by sqrt(c) to the unit ball,
    p = sqrt(c) x / (1 + sqrt(1 + c|x|^2)), so |p| = tanh(sqrt(c) d / 2) with d = dist0(x).
    """
    squared = _precise(x).pow(2).sum(-1, keepdim=True)
    return (math.sqrt(c) * _precise(x) / (1.0 + torch.sqrt(1.0 + c * squared))).to(x.dtype)


def poincare_radius(distance: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Radius in the unit Poincare ball of a point at hyperbolic `distance` from the origin: tanh(sqrt(c) d / 2).
    (...) -> (...)."""
    return torch.tanh(math.sqrt(c) * distance / 2.0)
