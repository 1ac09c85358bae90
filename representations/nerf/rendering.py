"""Volume rendering of ray samples: weights, compositing, and the top-K feature sum.

Convention: samples of R rays are held densely as `(R, S)` arrays in ray order (near to far);
a sample skipped by the sampler simply has density 0. With densities sigma and interval lengths
delta, alpha_i = 1 - exp(-sigma_i delta_i), transmittance T_i = exp(-sum_{j<i} sigma_j delta_j) and
weight w_i = T_i alpha_i, so sum_i w_i = 1 - exp(-sum_i sigma_i delta_i) <= 1 (the opacity).
"""

from __future__ import annotations

import torch


def compute_weights(sigmas: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """sigmas, deltas (R, S) >= 0 -> weights (R, S); each row sums to at most 1."""
    optical_depth = sigmas * deltas
    # Exclusive cumulative sum: the transmittance up to the start of each sample.
    accumulated = torch.cumsum(optical_depth, dim=-1) - optical_depth
    transmittance = torch.exp(-accumulated)
    alphas = 1.0 - torch.exp(-optical_depth)
    return transmittance * alphas


def expected_depth(weights: torch.Tensor, t_mid: torch.Tensor, opacity: torch.Tensor) -> torch.Tensor:
    """weights, t_mid (R, S), opacity (R,) -> (R,) mean termination distance given the ray ends
    in the volume (0 for a ray that never terminates), so depth is not pulled to 0 by transparency."""
    return (weights * t_mid).sum(dim=-1) / opacity.clamp(min=1e-10)


def top_k_samples(weights: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """weights (R, S) -> (values, indices) each (R, min(k, S)) of the k largest weights per ray,
    detached: the feature branch must not move geometry (the paper's language field)."""
    k = min(k, weights.shape[-1])
    values, indices = torch.topk(weights.detach(), k, dim=-1)
    return values, indices


def composite_packed(weights: torch.Tensor, values: torch.Tensor, ray_indices: torch.Tensor,
                     num_rays: int) -> torch.Tensor:
    """Weighted sum per ray of packed samples: weights (M,), values (M, C), ray_indices (M,)
    -> (num_rays, C). Rays with no sample get 0."""
    out = values.new_zeros(num_rays, values.shape[-1])
    return out.index_add(0, ray_indices, weights.unsqueeze(-1) * values)
