"""Hyperparameters of the splat field (INRIA 3DGS / gsplat DefaultStrategy constants where they apply)."""

from __future__ import annotations

import dataclasses

from representations.splat.strategy import DefaultStrategy


@dataclasses.dataclass
class SplatConfig:
    feature_dim: int = 32
    sh_degree: int = 3
    backend: str = "auto"  # auto | torch | gsplat (auto: gsplat for CUDA tensors when importable)
    seed: int = 0
    init_random_points: int = 10000  # used when SceneInit.points is None
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)

    # Learning rates (INRIA); means are multiplied by the scene scale and decay exponentially.
    lr_means: float = 1.6e-4
    lr_means_final: float = 1.6e-6
    lr_means_decay_steps: int = 30000
    lr_quats: float = 1e-3
    lr_scales: float = 5e-3
    lr_opacities: float = 5e-2
    lr_sh0: float = 2.5e-3
    lr_shN: float = 2.5e-3 / 20
    # The feature targets are tangent vectors of norm ~11 (the boundary radius), ~20x the scale of
    # colours: 2.5e-3 (LangSplat's rate for unit-scale features) left the feature loss at 36 after 400
    # demo steps, 2.5e-2 at 19.7 and 6e-2 at 19.1, with a lower RGB loss too (measured on the demo scene).
    lr_features: float = 5e-2

    # Coarse-to-fine: render at `c2f_start_factor` of the resolution, doubling every
    # `c2f_double_every` steps until full resolution (0 disables).
    c2f_start_factor: float = 0.25
    c2f_double_every: int = 500

    # Densification: the strategy's hyperparameters (gsplat DefaultStrategy values; the opacity reset
    # really fires here), set as field.splat.strategy.KEY.
    densify: bool = True
    strategy: DefaultStrategy = dataclasses.field(default_factory=DefaultStrategy)
