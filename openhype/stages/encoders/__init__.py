"""Crop encoders: masks of an image and strings -> features in one space (see `base`).

`build_encoder(spec)` rebuilds an encoder from its `spec` (as stored in the preprocess outputs);
`encoder_from_config(config)` builds the one a PreprocessConfig names ("label" or "openclip").
"""

from __future__ import annotations

from typing import Any

from openhype.core.config import PreprocessConfig
from openhype.core.errors import InputError
from openhype.stages.encoders.base import CropEncoder, normalise_rows
from representations.settings import choices

ENCODERS = choices(PreprocessConfig, "encoder")


def build_encoder(spec: dict[str, Any], device: str = "auto") -> CropEncoder:
    """The encoder described by `spec` (a `CropEncoder.spec` mapping)."""
    kind = spec.get("kind")
    if kind == "label":
        from openhype.stages.encoders.label import LabelEncoder

        return LabelEncoder(sigma=spec["sigma"], seed=spec.get("seed", 0),
                            target_similarity=spec.get("target_similarity"))
    if kind == "openclip":
        from openhype.stages.encoders.openclip import OpenClipEncoder

        return OpenClipEncoder(spec["model"], spec["checkpoint"], device=device)
    raise InputError(f"encoder spec: unknown kind {kind!r} (known: {', '.join(ENCODERS)})")


def encoder_from_config(config: Any) -> CropEncoder:
    """The encoder named by `config.encoder` (a PreprocessConfig)."""
    if config.encoder == "label":
        from openhype.stages.encoders.label import LabelEncoder

        calibrated = config.label_noise_sigma is None
        return LabelEncoder(sigma=config.label_noise_sigma, seed=config.label_noise_seed,
                            target_similarity=config.label_target_similarity if calibrated else None)
    if config.encoder == "openclip":
        from openhype.stages.encoders.openclip import OpenClipEncoder

        return OpenClipEncoder(config.openclip_model, config.openclip_checkpoint, device=config.device)
    raise InputError(f"preprocess.encoder: unknown encoder {config.encoder!r} (known: {', '.join(ENCODERS)})")


__all__ = ["CropEncoder", "ENCODERS", "build_encoder", "encoder_from_config", "normalise_rows"]
