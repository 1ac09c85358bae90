"""The raw (unactivated) parameters of a set of Gaussians and their initialisation from points.

Convention: `means (N, 3)` world units, `quats (N, 4)` wxyz unnormalised, `log_scales (N, 3)`,
`opacity_logits (N,)`, `sh0 (N, 1, 3)` DC coefficients, `shN (N, K - 1, 3)` higher bands
(K = (degree + 1)²), `features (N, D)`. Activations: scale = exp, opacity = sigmoid, quaternion
normalised. This is the layout that `ply.py` writes and the field trains.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from representations.sh import num_sh_bases, rgb_to_sh0, sh_rotation

PARAMETER_NAMES = ("means", "quats", "log_scales", "opacity_logits", "sh0", "shN", "features")
INIT_OPACITY = 0.1
MIN_SQUARED_DISTANCE = 1e-7  # INRIA clamps the 3-NN distance so coincident points stay finite


@dataclasses.dataclass
class Gaussians:
    """A set of N Gaussians (shapes in the module docstring)."""

    means: torch.Tensor
    quats: torch.Tensor
    log_scales: torch.Tensor
    opacity_logits: torch.Tensor
    sh0: torch.Tensor
    shN: torch.Tensor
    features: torch.Tensor

    def __post_init__(self) -> None:
        n = self.means.shape[0]
        expected = {"means": (n, 3), "quats": (n, 4), "log_scales": (n, 3), "opacity_logits": (n,),
                    "sh0": (n, 1, 3)}
        for name, shape in expected.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(f"Gaussians.{name} must have shape {shape}, got {tuple(getattr(self, name).shape)}")
        if self.shN.ndim != 3 or self.shN.shape[0] != n or self.shN.shape[2] != 3:
            raise ValueError(f"Gaussians.shN must have shape ({n}, K-1, 3), got {tuple(self.shN.shape)}")
        if round(math.sqrt(self.shN.shape[1] + 1)) ** 2 != self.shN.shape[1] + 1:
            raise ValueError(f"Gaussians.shN has {self.shN.shape[1]} bases; K - 1 must be 0, 3, 8 or 15")
        if self.features.ndim != 2 or self.features.shape[0] != n:
            raise ValueError(f"Gaussians.features must have shape ({n}, D), got {tuple(self.features.shape)}")

    @property
    def sh_degree(self) -> int:
        return round(math.sqrt(self.shN.shape[1] + 1)) - 1

    def __len__(self) -> int:
        return self.means.shape[0]

    def as_dict(self) -> dict[str, torch.Tensor]:
        return {name: getattr(self, name) for name in PARAMETER_NAMES}


def similarity_transformed(gaussians: Gaussians, rotation: torch.Tensor, translation: torch.Tensor,
                           scale: float) -> Gaussians:
    """`gaussians` moved by x -> scale R x + t (R (3, 3) a rotation, t (3,), scale > 0): means, orientations,
    sizes and the view-dependent colour (the SH bands rotated with R) follow, so the splat renders from moved
    cameras as it rendered from the old ones."""
    r = rotation.to(torch.float64)
    means = scale * gaussians.means.double() @ r.T + translation.to(torch.float64)
    turned = Rotation.from_matrix(r.numpy()) * Rotation.from_quat(gaussians.quats.double().numpy(), scalar_first=True)
    quats = torch.from_numpy(turned.as_quat(scalar_first=True))
    sh_matrix = sh_rotation(r.T, gaussians.sh_degree)  # the colour along d is the old colour along R^T d
    coefficients = torch.cat([gaussians.sh0, gaussians.shN], dim=1).double()
    rotated = torch.einsum("jk,nkc->njc", sh_matrix, coefficients).float()
    return Gaussians(means=means.float(), quats=quats.float(), log_scales=gaussians.log_scales + math.log(scale),
                     opacity_logits=gaussians.opacity_logits, sh0=rotated[:, :1].contiguous(),
                     shN=rotated[:, 1:].contiguous(), features=gaussians.features)


def nearest_neighbour_log_scales(points: torch.Tensor) -> torch.Tensor:
    """(N, 3) points -> (N, 3) log-scales: log sqrt(mean squared distance to the 3 nearest neighbours)."""
    xyz = points.detach().cpu().double().numpy()
    if len(xyz) < 2:
        return torch.zeros(len(xyz), 3) + math.log(0.01)
    k = min(4, len(xyz))  # the point itself plus up to 3 neighbours
    distances, _ = cKDTree(xyz).query(xyz, k=k)
    mean_sq = np.maximum((distances[:, 1:] ** 2).mean(axis=1), MIN_SQUARED_DISTANCE)
    log_scale = torch.from_numpy(np.log(np.sqrt(mean_sq))).float()
    return log_scale[:, None].repeat(1, 3)


def gaussians_from_points(points: torch.Tensor, colors: torch.Tensor | None, sh_degree: int,
                          feature_dim: int) -> Gaussians:
    """INRIA initialisation: one isotropic Gaussian per point, opacity 0.1, identity rotation,
    DC colour from `colors (N, 3)` in [0, 1] (grey when None), zero higher SH bands and features."""
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"points must have shape (N > 0, 3), got {tuple(points.shape)}")
    if not torch.isfinite(points).all():
        raise ValueError("points contain NaN or infinite values")
    n = points.shape[0]
    if colors is None:
        colors = torch.full((n, 3), 0.5)
    if tuple(colors.shape) != (n, 3):
        raise ValueError(f"colors must have shape ({n}, 3), got {tuple(colors.shape)}")
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1.0
    return Gaussians(
        means=points.detach().float().clone(),
        quats=quats,
        log_scales=nearest_neighbour_log_scales(points),
        opacity_logits=torch.full((n,), math.log(INIT_OPACITY / (1 - INIT_OPACITY))),
        sh0=rgb_to_sh0(colors.detach().float().clamp(0, 1))[:, None, :],
        shN=torch.zeros(n, num_sh_bases(sh_degree) - 1, 3),
        features=torch.zeros(n, feature_dim),
    )


def random_points(bounds_min: torch.Tensor, bounds_max: torch.Tensor, count: int,
                  generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """`count` uniform points (count, 3) in the box and random colours (count, 3) in [0, 1]."""
    low, high = bounds_min.float(), bounds_max.float()
    points = low + (high - low) * torch.rand(count, 3, generator=generator)
    return points, torch.rand(count, 3, generator=generator)
