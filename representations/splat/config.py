"""Hyperparameters of the splat field (INRIA 3DGS / gsplat DefaultStrategy constants where they apply).

Torch-free, so that loading a config stays instant.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from representations.settings import setting


@dataclasses.dataclass(frozen=True)
class StrategyConfig:
    """Densification and pruning (`strategy.DefaultStrategy` runs them): gsplat DefaultStrategy values,
    except the schedule sized for the demo's 1000 steps (docs/results/training-schedule.md): refining from
    step 333 every 67 steps (gsplat's 500 / 100 scaled by 2/3 with the steps) and a growth threshold of 3e-4
    instead of 2e-4 (fewer Gaussians; the original schedule's test PSNR in 46% of its training time)."""

    prune_opa: float = setting(0.005, minimum=0, below=1)
    grow_grad2d: float = setting(0.0003, minimum=0)
    grow_scale3d: float = setting(0.01, minimum=0)
    prune_scale3d: float = setting(0.1, above=0)
    refine_start_iter: int = setting(333, minimum=0)
    refine_stop_iter: int = setting(15000, minimum=0)
    refine_every: int = setting(67, minimum=1)
    reset_every: int = setting(3000, minimum=1)
    reset_opacity: float = setting(0.01, above=0, below=1)
    split_scale_divisor: float = setting(1.6, above=1)
    # densification stops growing at this many Gaussians (a warning says when it first cuts, and
    # strategy_state["capped"] counts the growths refused); an imported splat is not capped
    max_gaussians: int = setting(1_000_000, minimum=1)


@dataclasses.dataclass
class SplatConfig:
    feature_dim: int = setting(32, minimum=1)
    sh_degree: int = setting(3, minimum=0, maximum=3)
    backend: Literal["auto", "torch", "gsplat"] = "auto"  # auto: gsplat for CUDA tensors when importable
    seed: int = setting(0, minimum=0)
    init_random_points: int = setting(10000, minimum=1)  # used when SceneInit.points is None
    background: tuple[float, float, float] = setting((0.0, 0.0, 0.0), minimum=0.0, maximum=1.0)

    # Learning rates (INRIA); means are multiplied by the scene scale and decay exponentially.
    lr_means: float = setting(1.6e-4, above=0)
    lr_means_final: float = setting(1.6e-6, above=0)
    lr_means_decay_steps: int = setting(30000, minimum=1)
    lr_quats: float = setting(1e-3, minimum=0)
    lr_scales: float = setting(5e-3, minimum=0)
    lr_opacities: float = setting(5e-2, minimum=0)
    lr_sh0: float = setting(2.5e-3, minimum=0)
    lr_shN: float = setting(2.5e-3 / 20, minimum=0)
    # The feature targets are tangent vectors of norm ~11 (the boundary radius), ~20x the scale of
    # colours: 2.5e-3 (LangSplat's rate for unit-scale features) left the feature loss at 36 after 400
    # demo steps, 2.5e-2 at 19.7 and 6e-2 at 19.1, with a lower RGB loss too (measured on the demo scene).
    # Whether the feature loss may move the geometry (means, scales, opacities); False composites the
    # features with the geometry detached, as the paper's language field detaches positions.
    features_move_geometry: bool = True
    lr_features: float = setting(5e-2, minimum=0)
    # The feature rate decays exponentially to `lr_features_final` over `lr_features_decay_steps` (None:
    # no decay). With a constant rate Adam keeps each Gaussian's feature moving by about the rate every
    # step, around the average of the views' targets rather than at it.
    lr_features_final: float | None = setting(None, minimum=0)
    lr_features_decay_steps: int = setting(1500, minimum=1)

    # Coarse-to-fine: render at `c2f_start_factor` of the resolution, doubling every
    # `c2f_double_every` steps until full resolution (0 disables).
    c2f_start_factor: float = setting(0.25, above=0, maximum=1)
    c2f_double_every: int = setting(333, minimum=0)  # quarter, half, full resolution for a third each

    # Densification: the strategy's hyperparameters (gsplat DefaultStrategy values; the opacity reset
    # really fires here), set as field.splat.strategy.KEY.
    densify: bool = True
    strategy: StrategyConfig = dataclasses.field(default_factory=StrategyConfig)
