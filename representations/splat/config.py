"""Hyperparameters of the splat field (INRIA 3DGS constants where they apply)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class SplatConfig:
    feature_dim: int = 32
    sh_degree: int = 3
    backend: str = "auto"  # auto | cpu | gsplat
