"""The hyperbolic auto-encoder: language features <-> points on the Lorentz hyperboloid.

Convention: inputs are language-aligned features `(N, input_dim)` (L2-normalised here); latents are
space components of hyperboloid points `(N, latent_dim)` (see `hyperbolic.lorentz`); decoded features
are unit vectors `(N, input_dim)`. Layer sizes follow the authors' release (512 -> 512 -> 256 -> 128 ->
64 -> 32 by default); the input dimension is a parameter (the sentence model gives 384). The checkpoint
(`to_checkpoint`) stores the architecture and the curvature, and every later stage reads the curvature from it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from hyperbolic import lorentz


@dataclasses.dataclass(frozen=True)
class AutoencoderSpec:
    input_dim: int = 512
    hidden_dims: tuple[int, ...] = (512, 256, 128, 64)
    latent_dim: int = 32
    curvature: float = 1.0


def _mlp(dims: list[int], activate_last: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for index, (size_in, size_out) in enumerate(zip(dims[:-1], dims[1:])):
        if index > 0:
            layers.append(nn.GELU())
        layers.append(nn.Linear(size_in, size_out))
    if activate_last:
        layers.append(nn.GELU())
    return nn.Sequential(*layers)


class HyperbolicAutoencoder(nn.Module):
    """Encoder: Linear layers with GELU between them, no activation after the last, then expmap0.
    Decoder: logmap0, Linear + GELU per layer, a final Linear to input_dim, then L2 normalisation."""

    def __init__(self, spec: AutoencoderSpec = AutoencoderSpec()):
        super().__init__()
        self.spec = spec
        encoder_dims = [spec.input_dim, *spec.hidden_dims, spec.latent_dim]
        self.encoder = _mlp(encoder_dims, activate_last=False)
        decoder_dims = [spec.latent_dim, *reversed(spec.hidden_dims)]
        self.decoder = nn.Sequential(_mlp(decoder_dims, activate_last=True),
                                     nn.Linear(decoder_dims[-1], spec.input_dim))

    @property
    def curvature(self) -> float:
        return self.spec.curvature

    def encode_tangent(self, features: torch.Tensor) -> torch.Tensor:
        """(N, input_dim) -> (N, latent_dim) tangent vectors at the origin."""
        if features.shape[-1] != self.spec.input_dim:
            raise ValueError(f"features have dimension {features.shape[-1]}, the auto-encoder takes "
                             f"{self.spec.input_dim}")
        return self.encoder(F.normalize(features, dim=-1))

    def encode(self, features: torch.Tensor) -> torch.Tensor:
        """(N, input_dim) -> (N, latent_dim) hyperboloid points (space components)."""
        return lorentz.expmap0(self.encode_tangent(features), c=self.curvature)

    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """(..., latent_dim) hyperboloid points -> (..., input_dim) unit vectors."""
        return self.decode_tangent(lorentz.logmap0(latents, c=self.curvature))

    def decode_tangent(self, tangents: torch.Tensor) -> torch.Tensor:
        """(..., latent_dim) tangent vectors at the origin -> (..., input_dim) unit vectors."""
        return F.normalize(self.decoder(tangents), dim=-1)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, input_dim) -> latents (N, latent_dim), reconstructions (N, input_dim)."""
        latents = self.encode(features)
        return latents, self.decode(latents)

    def to_checkpoint(self, metadata: dict[str, Any] | None = None) -> dict[str, Any]:
        """Architecture, curvature, weights and `metadata` as one mapping (what `torch.save` stores;
        the caller writes it, atomically)."""
        return {"spec": dataclasses.asdict(self.spec), "state_dict": self.state_dict(),
                "metadata": dict(metadata or {})}

    @classmethod
    def from_checkpoint(cls, checkpoint: dict[str, Any]) -> tuple[HyperbolicAutoencoder, dict[str, Any]]:
        """The auto-encoder of a `to_checkpoint` mapping (in eval mode) and its metadata.
        Raises KeyError / TypeError / RuntimeError when the mapping is not such a checkpoint."""
        spec_fields = dict(checkpoint["spec"])
        spec_fields["hidden_dims"] = tuple(spec_fields["hidden_dims"])
        model = cls(AutoencoderSpec(**spec_fields))
        model.load_state_dict(checkpoint["state_dict"])
        model.eval()
        return model, dict(checkpoint.get("metadata", {}))
