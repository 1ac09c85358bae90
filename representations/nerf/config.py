"""Hyperparameters of the NeRF field (tuned to train on a 2-core CPU in minutes).

Where the authors' release (nerfstudio Nerfacto with a language field) differs, the comment says
how and why: the release's grids (2^19 tables, 12-16 levels, 256-wide language MLP) are GPU-sized.
"""

from __future__ import annotations

import dataclasses

from representations.settings import setting


@dataclasses.dataclass
class NerfConfig:
    feature_dim: int = setting(32, minimum=1)
    rays_per_batch: int = setting(2048, minimum=1)  # CPU: more, cheaper steps beat fewer large ones in a few minutes
    seed: int = setting(0, minimum=0)  # jitter of the ray samples and the occupancy-grid probes

    # Scene box: SceneInit's box grown by this fraction of its size on every side.
    bounds_margin: float = setting(0.05, minimum=0)
    near: float = setting(0.05, minimum=0)  # world units in front of the camera where sampling starts

    # Geometry and colour: hash grid -> density MLP -> (density, geometry feature) -> colour MLP.
    num_levels: int = setting(12, minimum=1)
    features_per_level: int = setting(2, minimum=1)
    log2_table_size: int = setting(17, minimum=1, maximum=24)
    base_resolution: int = setting(16, minimum=1)
    max_resolution: int = setting(512, minimum=1)
    density_hidden_dim: int = setting(64, minimum=1)
    density_hidden_layers: int = setting(1, minimum=0)
    geometry_feature_dim: int = setting(15, minimum=1)
    color_hidden_dim: int = setting(64, minimum=1)
    color_hidden_layers: int = setting(1, minimum=0)
    # SH degree of the view-direction encoding (`representations.sh`): (3 + 1)^2 = 16 bases
    direction_sh_degree: int = setting(3, minimum=0, maximum=3)
    # Raw density offset (nerfstudio's -1): a fresh field has density e^-1 ~ 0.37. The density's
    # gradient through exp is the density itself, so a very negative offset (it was -7) starves the
    # density of gradient next to the colour's in the shared layers: opacity grew far too slowly.
    density_bias: float = -1.0

    # Feature branch (the release's language field): its own hash grid and MLP, positions
    # detached; two 12-level grids and a 256-wide MLP in the release, smaller here for the CPU.
    feature_num_levels: int = setting(8, minimum=1)
    feature_features_per_level: int = setting(4, minimum=1)
    feature_log2_table_size: int = setting(17, minimum=1, maximum=24)
    feature_base_resolution: int = setting(16, minimum=1)
    feature_max_resolution: int = setting(256, minimum=1)
    feature_hidden_dim: int = setting(64, minimum=1)
    feature_hidden_layers: int = setting(1, minimum=0)
    feature_top_k: int = setting(24, minimum=1)  # the feature is the weighted sum over the top-24 samples by weight
    # Of those, samples below this share of the ray's largest weight are not evaluated (together
    # they move the sum by at most top_k * this * |f|); saves most evaluations on a trained field.
    feature_min_weight: float = setting(1e-4, minimum=0)

    # Ray marching and empty-space skipping.
    samples_per_diagonal: int = setting(256, minimum=1)  # step = box diagonal / this
    # 64^3 seeded from the points (dilated by one cell) leaves ~0.1% of rays without a sample on
    # the synthetic room; 128^3 left 6% (the points are too sparse for its cells).
    occupancy_resolution: int = setting(64, minimum=1)
    occupancy_update_every: int = setting(16, minimum=1)
    # share of the empty cells re-measured per update
    occupancy_probe_fraction: float = setting(0.125, minimum=0, maximum=1)
    occupancy_warmup_steps: int = setting(256, minimum=0)  # with SceneInit points the grid keeps to them until then
    # A sample whose alpha (~ density * step) is below the cut-off is dropped from rendering; a cell
    # is skipped when its measured density gives alpha below the grid's threshold, set lower than
    # the cut-off so a cell's density underestimated by the probes still stays below the cut-off.
    render_alpha_cutoff: float = setting(1e-4, minimum=0)
    occupancy_alpha_threshold: float = setting(5e-5, minimum=0)
    occupancy_points_per_cell: int = setting(2, minimum=1)  # random density probes per cell and update (their max)
    # Per-update decay of a cell's remembered density (Instant-NGP: 0.95); faster here so the few
    # hundred steps of a CPU run can empty a cell: a dense surface cell is still kept for ~10 updates.
    occupancy_decay: float = setting(0.5, minimum=0, maximum=1)
    occupancy_dilation: int = setting(1, minimum=0)
    occupancy_point_dilation: int = setting(1, minimum=0)
    use_occupancy_grid: bool = True

    # Optimiser (Adam; the training loop sets eps = 1e-15).
    lr_encoding: float = setting(1e-2, above=0)
    lr_network: float = setting(1e-2, above=0)
    lr_feature: float = setting(1e-2, above=0)
    # The feature branch's rate decays exponentially to `lr_feature_final` over `lr_feature_decay_steps`
    # (None: no decay); a constant rate keeps the features moving around the views' average.
    lr_feature_final: float | None = setting(None, above=0)
    lr_feature_decay_steps: int = setting(1500, minimum=1)

    # torch.compile the hash-grid lookup (falls back to eager if compiling fails). Off by default:
    # on the 2-core CPU it took ~45 s to compile and made the lookup ~1.4x faster (a training step
    # ~1.2x), which pays back only after ~1000 steps; a run that reaches 26 dB is 600-800.
    compile: bool = False
    render_chunk: int = setting(8192, minimum=1)  # rays per chunk when rendering a whole image
