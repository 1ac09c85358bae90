"""Per-pixel feature supervision of a field from the auto-encoder's latents.

Convention: every train pixel is supervised by the target of the SMALLEST mask covering it (the lowest
level of its hierarchy); pixels covered by no mask are not supervised. Targets are tangent vectors at
the origin: by default the mask latent extrapolated along its geodesic to the boundary (the paper);
`train.target = latent` uses the mask's own latent (ablation: no extrapolation). The loss is the
geodesic field loss of `hyperbolic.losses` or, as an ablation, `train.feature_loss = tangent_mse`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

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


def pixel_loss(name: str, curvature: float) -> PixelLoss:
    """The per-pixel loss called `name` (a `TrainConfig.feature_loss` choice): (P, D), (P, D) -> (P,)."""
    if name == "geodesic":
        return functools.partial(losses.field_feature_loss, c=curvature)
    if name == "tangent_mse":
        return losses.tangent_mse_loss
    raise ValueError(f"train.feature_loss: no loss {name!r}")


def build_supervision(mask_data: MaskData, latents: MaskLatents, config: TrainConfig) -> FeatureSupervision:
    """Index maps (train frame -> (H, W) row of the target table) and the target table (M, D)."""
    if [r.name for r in mask_data.train] != latents.image_names:
        raise InputError("RUN/autoencoder/latents.npz does not match RUN/preprocess (run `openhype train-ae` again)")
    table = latents.targets if config.target == "extrapolated" else latents.tangents
    index_maps = {}
    for image, record in enumerate(mask_data.train):
        smallest = torch.from_numpy(record.smallest_covering()) if len(record) else None
        if smallest is None:
            continue
        rows = latents.rows(image)
        index_maps[record.name] = torch.where(smallest >= 0, smallest + rows.start, smallest)
    return FeatureSupervision(torch.from_numpy(table).float(), index_maps,
                              pixel_loss(config.feature_loss, latents.curvature), config.feature_loss_weight)
