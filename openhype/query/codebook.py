"""A codebook of Gaussian features: at most `query.codebook` geodesics are decoded for any number of Gaussians.

Convention: features (N, D) are the Gaussians' tangent vectors at the origin. When N exceeds the codebook's
size C, the features are clustered by k-means (scikit-learn's Lloyd iterations from C distinct Gaussians
drawn with a fixed seed, fitted on a seeded sample of at most `FIT_SHARE` x C Gaussians) and each Gaussian is
answered by its cluster's centre: centres (C, D) float32 and index (N,) int32. Fewer Gaussians than C keep
their own features (index the identity). Assigning N Gaussians costs N x C x D multiply-adds, done by
scikit-learn in blocks (its memory does not grow with N beyond the (N,) labels); the decoded cache then holds
C x T x F float16 values whatever N is (20 steps, F = 384: 15 KB per centre, 252 MB at C = 16,384).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import torch

FIT_SHARE = 8  # Gaussians sampled per centre to fit the centres on (all of them when fewer)
FIT_ITERATIONS = 10  # Lloyd iterations of the fit: the centres start on Gaussians, and barely move after 10
SEED = 0


@dataclasses.dataclass
class Codebook:
    """centres (K, D) float32 on the features' device; index (N,) int32 on the CPU, the centre of each Gaussian."""

    centres: torch.Tensor
    index: torch.Tensor

    @property
    def size(self) -> int:
        return self.centres.shape[0]


def feature_codebook(features: torch.Tensor, size: int) -> Codebook:
    """(N, D) features -> their codebook of at most `size` centres (module docstring); `size` 0: none."""
    count = features.shape[0]
    if size == 0 or count <= size:
        return Codebook(features.float(), torch.arange(count, dtype=torch.int32))
    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning

    values = features.detach().float().cpu().numpy()
    rng = np.random.default_rng(SEED)
    fitted_on = values[np.sort(rng.choice(count, min(count, FIT_SHARE * size), replace=False))]
    start = fitted_on[np.sort(rng.choice(len(fitted_on), size, replace=False))]
    kmeans = KMeans(n_clusters=size, init=start, n_init=1, max_iter=FIT_ITERATIONS, random_state=SEED)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # Gaussians that coincide: fewer distinct centres
        kmeans.fit(fitted_on)
    index = kmeans.predict(values).astype(np.int32)
    centres = torch.from_numpy(kmeans.cluster_centers_.astype(np.float32)).to(features.device)
    return Codebook(centres, torch.from_numpy(index))
