"""Label-free statistics of an auto-encoder's latent layout, from the train masks alone (`benchmarks.bench_layouts`).

The consensus of features encodes a region's features averaged over the views that show it, an input the
auto-encoder never trained on. Before any field exists the views are not matched, so a region's mean is
stood in for by a *neighbour mean*: each train mask's unit feature averaged with its `neighbours` most
similar masks of other images (the same region seen elsewhere is, but for the encoder's noise, the most
similar), normalised. The statistics (each a mean over the masks, higher is better):
- `fidelity_masks`, `fidelity_means`: cos(decode(encode(x)), x) for the masks and for their neighbour means;
- `boundary_means`: the same with the latent pushed to the boundary (the target a query walks from);
- `boundary_means_p10`: the mean of the worst tenth of `boundary_means`' terms (a failed layout fails a few
  regions, not all);
- `neighbour_agreement`: the share of each neighbour mean's 10 nearest neighbour means (by feature) that
  are also among its 10 nearest by latent direction (sibling regions sharing a direction lower it).

`track_statistics` reads the layout on the tracks' means instead (the masks matched across views,
`openhype.stages.supervision.initial_tracks`), the inputs the consensus encodes.

Features (K, F) float, rows unit or not; image_index (K,) int, each mask's image.
"""

from __future__ import annotations

import numpy as np
import torch

from hyperbolic import lorentz
from hyperbolic.autoencoder import HyperbolicAutoencoder

AGREEMENT_K = 10
DENOISED_RANK = 32  # as `autoencoder.denoised_rank`'s copies


def neighbour_means(features: torch.Tensor, image_index: torch.Tensor, neighbours: int) -> torch.Tensor:
    """(K, F) features, (K,) image ids -> (K, F) unit rows: each mask's unit feature averaged with its
    `neighbours` most similar masks of other images. Memory K x K."""
    units = torch.nn.functional.normalize(features.double(), dim=-1)
    similarity = units @ units.T
    similarity[image_index[:, None] == image_index[None, :]] = -torch.inf  # itself and its own image
    take = min(neighbours, int((similarity[0] > -torch.inf).sum()) if len(units) else 0)
    if take == 0:
        return units
    nearest = similarity.topk(take, dim=1).indices  # (K, take)
    return torch.nn.functional.normalize(units + units[nearest].sum(1), dim=-1)


def _worst_tenth(values: torch.Tensor) -> float:
    """The mean of the lowest tenth of `values` (N,) (at least one)."""
    return float(values.sort().values[:max(1, len(values) // 10)].mean())


def _agreement(means: torch.Tensor, directions: torch.Tensor) -> float:
    k = min(AGREEMENT_K, len(means) - 1)
    if k < 1:
        return 1.0
    eye = torch.eye(len(means), dtype=torch.bool)
    by_feature = (means @ means.T).masked_fill(eye, -torch.inf).topk(k, dim=1).indices
    by_latent = (directions @ directions.T).masked_fill(eye, -torch.inf).topk(k, dim=1).indices
    shared = (by_feature[:, :, None] == by_latent[:, None, :]).any(-1).double().mean()
    return float(shared)


@torch.no_grad()
def layout_statistics(model: HyperbolicAutoencoder, features: np.ndarray | torch.Tensor,
                      image_index: np.ndarray | torch.Tensor, neighbours: int = 4) -> dict[str, float]:
    """The module's statistics of `model`'s layout on the train masks (features (K, F), image_index (K,))."""
    features = torch.as_tensor(np.asarray(features), dtype=torch.float32)
    image_index = torch.as_tensor(np.asarray(image_index), dtype=torch.long)
    units = torch.nn.functional.normalize(features.double(), dim=-1)
    means = neighbour_means(features, image_index, neighbours)
    c = model.curvature

    def cosine(decoded: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        return (decoded.double() * rows).sum(-1)

    tangents = model.encode_tangent(means.float())
    boundary = cosine(model.decode_tangent(lorentz.to_boundary(tangents, c=c)), means)
    directions = torch.nn.functional.normalize(tangents.double(), dim=-1)
    basis = torch.linalg.svd(units, full_matrices=False).Vh[:DENOISED_RANK]
    denoised = torch.nn.functional.normalize(units @ basis.T @ basis, dim=-1)
    denoised_boundary = cosine(model.decode_tangent(lorentz.to_boundary(model.encode_tangent(denoised.float()), c=c)),
                               denoised)
    return {
        "boundary_denoised": float(denoised_boundary.mean()),
        "boundary_denoised_p10": _worst_tenth(denoised_boundary),
        "fidelity_masks": float(cosine(model.decode_tangent(model.encode_tangent(units.float())), units).mean()),
        "fidelity_means": float(cosine(model.decode_tangent(tangents), means).mean()),
        "boundary_means": float(boundary.mean()),
        "boundary_means_p10": _worst_tenth(boundary),
        "neighbour_agreement": _agreement(means, directions),
    }


@torch.no_grad()
def track_statistics(model: HyperbolicAutoencoder, features: np.ndarray | torch.Tensor, labels: np.ndarray,
                     min_size: int = 3) -> dict[str, float]:
    """The layout read on the inputs the consensus encodes: each track's (`labels` (K,),
    `supervision.initial_tracks`) mean unit feature, for tracks of at least `min_size` masks:
    - `boundary_tracks`, `boundary_tracks_p10`: cos(decode(target(m)), m), the mean and its worst tenth;
    - `track_confusion`: the share of tracks whose decoded target is nearer (by cosine) another track's mean
      than its own (a region that walks to a sibling: the red chair's target decoding to the blue chair)."""
    units = torch.nn.functional.normalize(torch.as_tensor(np.asarray(features)).double(), dim=-1)
    owner = torch.as_tensor(np.asarray(labels, dtype=np.int64))
    sizes = torch.bincount(owner)
    kept = torch.nonzero(sizes >= min_size).squeeze(1)
    if len(kept) < 2:
        return {"boundary_tracks": float("nan"), "boundary_tracks_p10": float("nan"), "track_confusion": float("nan")}
    sums = torch.zeros(len(sizes), units.shape[1], dtype=units.dtype).index_add_(0, owner, units)
    means = torch.nn.functional.normalize(sums[kept], dim=-1)
    c = model.curvature
    decoded = model.decode_tangent(lorentz.to_boundary(model.encode_tangent(means.float()), c=c)).double()
    similarity = decoded @ means.T  # (T, T): row t, the decoded target of track t against every track's mean
    own = similarity.diagonal()
    return {"boundary_tracks": float(own.mean()), "boundary_tracks_p10": _worst_tenth(own),
            "track_confusion": float((similarity.argmax(1) != torch.arange(len(means))).double().mean())}
