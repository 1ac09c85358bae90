"""Gaussians as viser draws them, and their colours for each `Show` mode.

Convention: viser takes centres (N, 3), world covariances (N, 3, 3) = R diag(s^2) R^T (R from the unit
quaternion wxyz, s = exp(log_scales)), colours (N, 3) and opacities (N, 1) in [0, 1]. The RGB colour is
the view-independent SH DC term (`representations.sh.sh0_to_rgb`; viser draws no higher SH bands).
Relevancy colours are turbo of the min-max scaled relevancy (`outputs.pictures.heat`); `both`
blends them over the RGB colour weighted by the evaluation protocol's normalisation (min-max, x2 - 1,
clipped to [0, 1]), so the more relevant half glows in heat colours and the rest keeps its own colour.
The same three modes colour a 2D view.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from openhype.core.scaling import min_max
from openhype.outputs.pictures import heat
from representations.sh import sh0_to_rgb
from representations.splat.gaussians import Gaussians

SHOW_MODES = ("RGB", "relevancy", "both")


@dataclasses.dataclass
class SplatArrays:
    """What `scene.add_gaussian_splats` takes: centers (N, 3), covariances (N, 3, 3), rgbs (N, 3),
    opacities (N, 1), all float32."""

    centers: np.ndarray
    covariances: np.ndarray
    rgbs: np.ndarray
    opacities: np.ndarray

    def __len__(self) -> int:
        return len(self.centers)


def rotation_matrices(quats: torch.Tensor) -> torch.Tensor:
    """(N, 4) quaternions wxyz (any norm) -> (N, 3, 3) rotations."""
    w, x, y, z = torch.nn.functional.normalize(quats.double(), dim=-1).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(-1, 3, 3)


def splat_arrays(gaussians: Gaussians) -> SplatArrays:
    """The viser arrays of a splat field's Gaussians, in its own world frame."""
    rotation = rotation_matrices(gaussians.quats)
    variance = torch.exp(2.0 * gaussians.log_scales.double())  # (N, 3)
    covariances = rotation @ torch.diag_embed(variance) @ rotation.transpose(1, 2)
    rgbs = sh0_to_rgb(gaussians.sh0[:, 0, :].double())
    opacities = torch.sigmoid(gaussians.opacity_logits.double())[:, None]
    return SplatArrays(gaussians.means.float().numpy(), covariances.float().numpy(), rgbs.float().numpy(),
                       opacities.float().numpy())


def shown_subset(arrays: SplatArrays, budget: int) -> np.ndarray | None:
    """The indices (sorted) of the at most `budget` Gaussians sent to the browser, the most visible first:
    opacity x size (the cube root of the covariance's determinant, a length); None when all fit."""
    if len(arrays) <= budget:
        return None
    size = np.cbrt(np.maximum(np.linalg.det(arrays.covariances.astype(np.float64)), 0.0)) ** 0.5
    visible = arrays.opacities[:, 0].astype(np.float64) * size
    return np.sort(np.argpartition(-visible, budget - 1)[:budget])


def subset(arrays: SplatArrays, shown: np.ndarray | None) -> SplatArrays:
    """The arrays of the Gaussians `shown` (all when None)."""
    if shown is None:
        return arrays
    return SplatArrays(arrays.centers[shown], arrays.covariances[shown], arrays.rgbs[shown], arrays.opacities[shown])


def scaled(relevancy: np.ndarray) -> np.ndarray:
    """Min-max scaled relevancy in [0, 1] (0 everywhere when it is flat)."""
    return min_max(relevancy.astype(np.float64))


def coloured(rgb: np.ndarray, relevancy: np.ndarray | None, show: str) -> np.ndarray:
    """(..., 3) RGB in [0, 1] and (...) relevancy (None: no prompt) -> (..., 3) colours for `show`."""
    if show not in SHOW_MODES:
        raise ValueError(f"show must be one of {SHOW_MODES}, got {show!r}")
    if relevancy is None or show == "RGB":
        return rgb.astype(np.float32)
    flat = relevancy.reshape(-1)
    colours = heat(flat).reshape(*relevancy.shape, 3)
    if show == "relevancy":
        return colours.astype(np.float32)
    weight = np.clip(2.0 * scaled(flat) - 1.0, 0.0, 1.0).reshape(*relevancy.shape, 1)
    return ((1.0 - weight) * rgb + weight * colours).astype(np.float32)
