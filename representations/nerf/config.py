"""Hyperparameters of the NeRF field."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class NerfConfig:
    feature_dim: int = 32
    rays_per_batch: int = 4096
