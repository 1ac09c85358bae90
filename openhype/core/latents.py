"""Every train mask's hyperbolic latent and its extrapolated supervision target.

Convention: `MaskLatents` holds, for the train images of a run in preprocess order, flat arrays over
all masks with `offsets` (image k's masks are rows offsets[k]:offsets[k+1]): `latents (M, D)` points on
the hyperboloid (space components), `tangents (M, D)` their log at the origin, `targets (M, D)` the
tangents pushed along their geodesic to the boundary radius (the paper's extrapolated targets).
Stored as `RUN/autoencoder/latents.npz` by the run store (`openhype.core.run_store`).
"""

from __future__ import annotations

import dataclasses
import io
import zipfile

import numpy as np
import torch

from hyperbolic import lorentz
from hyperbolic.autoencoder import HyperbolicAutoencoder
from openhype.core.errors import InputError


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
def encode_masks(model: HyperbolicAutoencoder,
                 features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mask features (M, F) -> latents, tangents and extrapolated targets, each (M, D), on the features'
    device."""
    latents = model.encode(features)
    tangents = lorentz.logmap0(latents, c=model.curvature)
    return latents, tangents, lorentz.to_boundary(tangents, c=model.curvature)


def compute_mask_latents(model: HyperbolicAutoencoder, image_names: list[str],
                         features: list[np.ndarray]) -> MaskLatents:
    """Encode each image's mask features (N_k, F) and extrapolate them to the boundary."""
    offsets = np.cumsum([0] + [len(f) for f in features]).astype(np.int64)
    stacked = torch.from_numpy(np.concatenate(features).astype(np.float32))
    latents, tangents, targets = encode_masks(model, stacked)
    return MaskLatents(list(image_names), offsets, latents.numpy(), tangents.numpy(), targets.numpy(),
                       model.curvature)


def latents_to_bytes(value: MaskLatents) -> bytes:
    """The .npz bytes of `value` (RUN/autoencoder/latents.npz; written by the run store)."""
    buffer = io.BytesIO()
    np.savez(buffer, image_names=np.array(value.image_names), offsets=value.offsets, latents=value.latents,
             tangents=value.tangents, targets=value.targets, curvature=np.float64(value.curvature))
    return buffer.getvalue()


def latents_from_bytes(data: bytes, where: str) -> MaskLatents:
    """Parse `latents_to_bytes` output; `InputError` naming `where` when it is damaged."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
            value = MaskLatents([str(n) for n in arrays["image_names"]], arrays["offsets"], arrays["latents"],
                                arrays["tangents"], arrays["targets"], float(arrays["curvature"]))
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise InputError(f"{where}: not a readable latents file ({type(error).__name__}); run "
                         "`openhype train-ae RUN` again") from None
    rows = len(value.latents)
    if not (value.tangents.shape == value.targets.shape == value.latents.shape and len(value.offsets) >= 1
            and int(value.offsets[-1]) == rows and len(value.image_names) == len(value.offsets) - 1):
        raise InputError(f"{where}: inconsistent array shapes; run `openhype train-ae RUN` again")
    if not (np.isfinite(value.latents).all() and np.isfinite(value.targets).all()):
        raise InputError(f"{where}: contains NaN or infinite values; run `openhype train-ae RUN` again")
    return value
