"""Per-pixel feature supervision of a field from the auto-encoder's latents (or the masks' features).

Convention: every train pixel is supervised by the target of the SMALLEST mask covering it (the lowest
level of its hierarchy); pixels covered by no mask are not supervised. Targets are tangent vectors at
the origin: by default the mask latent extrapolated along its geodesic to the boundary (the paper);
`train.target = latent` uses the mask's own latent (ablation: no extrapolation); `train.target = clip`
uses the mask's encoder feature itself (the paper's CLIP row; the field renders language features).
The loss is `train.feature_loss` (`pixel_loss`): the tangent MSE (the default), the paper's geodesic field
loss of `hyperbolic.losses`, the angle + norm loss, or the geodesic at a reference radius.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import numpy as np
import torch

from hyperbolic import losses
from openhype.config import TrainConfig
from openhype.errors import InputError
from openhype.latents import MaskLatents
from openhype.mask_data import MaskData

PixelLoss = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (P, D), (P, D) -> (P,)


@dataclasses.dataclass
class FeatureSupervision:
    """Per-pixel feature targets of the train frames.

    targets: (K, D) target tangent vectors (one per mask); index_maps: frame name -> (H, W) long index
    into `targets`, -1 where no mask covers the pixel (not supervised); loss: per-pixel loss.
    """

    targets: torch.Tensor
    index_maps: dict[str, torch.Tensor]
    loss: PixelLoss
    weight: float = 1.0

    def to(self, device: torch.device) -> FeatureSupervision:
        return FeatureSupervision(self.targets.to(device), {k: v.to(device) for k, v in self.index_maps.items()},
                                  self.loss, self.weight)


LANGUAGE_LOSSES = ("tangent_mse", "angle_norm")  # losses that make sense on encoder features (target clip)


def pixel_loss(config: TrainConfig, curvature: float) -> PixelLoss:
    """The per-pixel loss `config.feature_loss` names: (P, D), (P, D) -> (P,)."""
    name = config.feature_loss
    if name == "geodesic":
        return functools.partial(losses.field_feature_loss, c=curvature)
    if name == "tangent_mse":
        return losses.tangent_mse_loss
    if name == "angle_norm":
        return losses.angle_norm_loss
    if name == "geodesic_at_radius":
        return functools.partial(losses.geodesic_at_radius_loss, radius=config.reference_radius, c=curvature)
    raise ValueError(f"train.feature_loss: no loss {name!r}")


def build_supervision(mask_data: MaskData, latents: MaskLatents, config: TrainConfig) -> FeatureSupervision:
    """Index maps (train frame -> (H, W) row of the target table) and the target table (M, D)."""
    if [r.name for r in mask_data.train] != latents.image_names:
        raise InputError("RUN/autoencoder/latents.npz does not match RUN/preprocess (run `openhype train-ae` again)")
    if config.target == "clip" and config.feature_loss not in LANGUAGE_LOSSES:
        raise InputError(f"train.feature_loss: {config.feature_loss} is a loss on hyperbolic features; with "
                         f"train.target=clip use {' or '.join(LANGUAGE_LOSSES)}")
    if config.target == "clip":
        table = np.concatenate([record.features for record in mask_data.train]).astype(np.float32)
    else:
        table = latents.targets if config.target == "extrapolated" else latents.tangents
    index_maps = {}
    for image, record in enumerate(mask_data.train):
        smallest = torch.from_numpy(record.smallest_covering()) if len(record) else None
        if smallest is None:
            continue
        rows = latents.rows(image)
        index_maps[record.name] = torch.where(smallest >= 0, smallest + rows.start, smallest)
    return FeatureSupervision(torch.from_numpy(table).float(), index_maps, pixel_loss(config, latents.curvature),
                              config.feature_loss_weight)
