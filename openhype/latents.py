"""Every train mask's hyperbolic latent and its extrapolated supervision target.

Convention: `MaskLatents` holds, for the train images of a run in preprocess order, flat arrays over
all masks with `offsets` (image k's masks are rows offsets[k]:offsets[k+1]): `latents (M, D)` points on
the hyperboloid (space components), `tangents (M, D)` their log at the origin, `targets (M, D)` the
tangents pushed along their geodesic to the boundary radius (the paper's extrapolated targets).
Stored as `RUN/autoencoder/latents.npz`.
"""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import numpy as np
import torch

from hyperbolic import lorentz
from hyperbolic.autoencoder import HyperbolicAutoencoder
from openhype import atomic
from openhype.errors import InputError


@dataclasses.dataclass
class MaskLatents:
    image_names: list[str]
    offsets: np.ndarray  # (K + 1,) int64
    latents: np.ndarray  # (M, D) float32
    tangents: np.ndarray  # (M, D) float32
    targets: np.ndarray  # (M, D) float32
    curvature: float

    def rows(self, image: int) -> slice:
        return slice(int(self.offsets[image]), int(self.offsets[image + 1]))


@torch.no_grad()
def compute_mask_latents(model: HyperbolicAutoencoder, image_names: list[str],
                         features: list[np.ndarray]) -> MaskLatents:
    """Encode each image's mask features (N_k, F) and extrapolate them to the boundary."""
    offsets = np.cumsum([0] + [len(f) for f in features]).astype(np.int64)
    stacked = torch.from_numpy(np.concatenate(features).astype(np.float32))
    latents = model.encode(stacked)
    tangents = lorentz.logmap0(latents, c=model.curvature)
    targets = lorentz.to_boundary(tangents, c=model.curvature)
    return MaskLatents(list(image_names), offsets, latents.numpy(), tangents.numpy(), targets.numpy(),
                       model.curvature)


def save_mask_latents(path: str | Path, value: MaskLatents) -> None:
    buffer = io.BytesIO()
    np.savez(buffer, image_names=np.array(value.image_names), offsets=value.offsets, latents=value.latents,
             tangents=value.tangents, targets=value.targets, curvature=np.float64(value.curvature))
    atomic.write_bytes(path, buffer.getvalue())


def load_mask_latents(path: str | Path) -> MaskLatents:
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: missing; run `openhype train-ae` first")
    with np.load(path) as data:
        return MaskLatents([str(n) for n in data["image_names"]], data["offsets"], data["latents"],
                           data["tangents"], data["targets"], float(data["curvature"]))
