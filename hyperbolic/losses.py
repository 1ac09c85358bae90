"""Losses of the auto-encoder (contrastive distance and angle, reconstruction) and of the field.

Convention: a batch of hierarchies is flat. `latents (N, D)` are hyperboloid points (space
components), `parent_index (N,)` holds the batch index of each mask's immediate parent (-1 for a root)
and `image_index (N,)` the image each mask comes from. Contrast follows the authors' release: for every
mask with a parent, the positive is the immediate parent; the negatives are the other masks of the same
image outside the mask's own ancestor/descendant chain (siblings included); masks of other images are
never candidates. Softmax cross-entropy is computed with logsumexp.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from hyperbolic import lorentz


def _as_batch_index(values: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(values, dtype=torch.long)


def lineage_matrix(parent_index: torch.Tensor) -> torch.Tensor:
    """related[i, j] is True when i is an ancestor of j (any depth).  (N,) -> (N, N) bool."""
    parent_index = _as_batch_index(parent_index)
    count = parent_index.shape[0]
    related = torch.zeros(count, count, dtype=torch.bool, device=parent_index.device)
    ancestor = parent_index.clone()
    children = torch.arange(count, device=parent_index.device)
    for _ in range(count):  # at most N levels; stops as soon as every chain reached its root
        alive = ancestor >= 0
        if not alive.any():
            break
        related[ancestor[alive], children[alive]] = True
        ancestor = torch.where(alive, parent_index[ancestor.clamp_min(0)], ancestor)
    return related


def contrast_candidates(parent_index: torch.Tensor, image_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows of the contrast: the masks that have a parent, and which masks each row may score.

    Returns `children (M,)` batch indices and `candidates (M, N)` bool: True at the immediate parent and
    at every negative (same image, not self, not an ancestor, not a descendant).
    """
    parent_index = _as_batch_index(parent_index)
    image_index = _as_batch_index(image_index)
    count = parent_index.shape[0]
    related = lineage_matrix(parent_index)
    same_image = image_index[:, None] == image_index[None, :]
    excluded = related | related.T | torch.eye(count, dtype=torch.bool, device=parent_index.device)
    candidates = same_image & ~excluded  # (N, N): row = child
    children = torch.nonzero(parent_index >= 0).squeeze(-1)
    candidates = candidates[children]
    candidates[torch.arange(children.shape[0], device=children.device), parent_index[children]] = True
    return children, candidates


def _contrastive(logits: torch.Tensor, children: torch.Tensor, candidates: torch.Tensor,
                 parent_index: torch.Tensor) -> torch.Tensor:
    """Mean over rows of -log softmax(logits)[parent] over the candidates.  logits (M, N)."""
    if children.numel() == 0:
        return logits.sum() * 0.0
    masked = logits.masked_fill(~candidates, float("-inf"))
    positive = logits[torch.arange(children.shape[0], device=children.device), parent_index[children]]
    return (torch.logsumexp(masked, dim=-1) - positive).mean()


def contrastive_distance_loss(latents: torch.Tensor, parent_index: torch.Tensor, image_index: torch.Tensor,
                              *, temperature: float = 0.2, c: float = 1.0) -> torch.Tensor:
    """L_d: logits -d(candidate, child)/tau.  latents (N, D) -> scalar."""
    parent_index = _as_batch_index(parent_index)
    children, candidates = contrast_candidates(parent_index, image_index)
    distances = lorentz.pairwise_dist(latents[children], latents, c=c)  # (M, N)
    return _contrastive(-distances / temperature, children, candidates, parent_index)


def contrastive_angle_loss(latents: torch.Tensor, parent_index: torch.Tensor, image_index: torch.Tensor,
                           *, temperature: float = 0.2, c: float = 1.0) -> torch.Tensor:
    """L_a: logits -theta(candidate, child)/tau, theta the exterior angle at the candidate.  -> scalar."""
    parent_index = _as_batch_index(parent_index)
    children, candidates = contrast_candidates(parent_index, image_index)
    angles = lorentz.pairwise_exterior_angle(latents, latents[children], c=c).T  # (M, N)
    return _contrastive(-angles / temperature, children, candidates, parent_index)


def reconstruction_loss(decoded: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
    """L_r: MSE between the unit-norm decoded output and the L2-normalised input.  (N, F) -> scalar."""
    return F.mse_loss(decoded, F.normalize(features, dim=-1))


def field_feature_loss(predicted: torch.Tensor, target: torch.Tensor, *, c: float = 1.0) -> torch.Tensor:
    """Per-ray field loss on tangent vectors: d_L(exp0(pred), exp0(target)) + (|pred| - |target|)^2.

    predicted, target (..., D) tangent vectors at the origin -> (...). The norm term uses the tangent
    norms (the release's choice): they equal the distances to the origin below the boundary and keep a
    radial gradient beyond it, where exp0 is clamped.
    """
    geodesic = lorentz.dist(lorentz.expmap0(predicted, c=c), lorentz.expmap0(target, c=c), c=c)
    norm_gap = lorentz.safe_norm(predicted).squeeze(-1) - lorentz.safe_norm(target).squeeze(-1)
    return geodesic + norm_gap.pow(2)


def tangent_mse_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Ablation: squared Euclidean error of the tangent vectors, mean over D.  (..., D) -> (...)."""
    return (predicted - target).pow(2).mean(-1)


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / lorentz.safe_norm(x)


def angle_norm_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """A field loss that averages views: |target|^2 (1 - cos angle) + (|pred| - |target|)^2.  (..., D) -> (...).

    For a small angle the first term is half the squared arc |target| angle at the target's radius, so the
    sum over several views' targets is minimised by their mean direction (a quadratic in the angle, where
    the geodesic distance between boundary points grows like 2 ln angle and pulls the prediction onto one
    target). Unlike the tangent MSE, whose direction term 2 |pred| |target| (1 - cos) shrinks the norm where
    the targets disagree, the norm is pulled only by its own term, to the targets' radius (the boundary).
    Finite at the origin and for coincident vectors (the unit vectors use `safe_norm`).
    """
    cosine = (_unit(predicted) * _unit(target)).sum(-1)
    target_norm = lorentz.safe_norm(target).squeeze(-1)
    return target_norm.pow(2) * (1.0 - cosine) + (lorentz.safe_norm(predicted).squeeze(-1) - target_norm).pow(2)


def geodesic_at_radius_loss(predicted: torch.Tensor, target: torch.Tensor, *, radius: float = 1.0,
                            c: float = 1.0) -> torch.Tensor:
    """The geodesic loss with both directions first moved to a reference `radius` (where the hyperbolic
    distance is nearly linear in the angle, so views are averaged in the sense of a median), plus the
    release's norm term at their own radii.  (..., D) -> (...)."""
    at_radius = lorentz.dist(lorentz.expmap0(radius * _unit(predicted), c=c),
                             lorentz.expmap0(radius * _unit(target), c=c), c=c)
    norm_gap = lorentz.safe_norm(predicted).squeeze(-1) - lorentz.safe_norm(target).squeeze(-1)
    return at_radius + norm_gap.pow(2)
