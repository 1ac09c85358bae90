"""Hyperparameters of the NeRF field (tuned to train on a 2-core CPU in minutes).

Where the authors' release (nerfstudio Nerfacto with a language field) differs, the comment says
how and why: the release's grids (2^19 tables, 12-16 levels, 256-wide language MLP) are GPU-sized.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class NerfConfig:
    feature_dim: int = 32
    rays_per_batch: int = 4096
    seed: int = 0  # jitter of the ray samples and the occupancy-grid probes

    # Scene box: SceneInit's box grown by this fraction of its size on every side.
    bounds_margin: float = 0.05
    near: float = 0.05  # world units in front of the camera where sampling starts

    # Geometry and colour: hash grid -> density MLP -> (density, geometry feature) -> colour MLP.
    num_levels: int = 12
    features_per_level: int = 2
    log2_table_size: int = 17
    base_resolution: int = 16
    max_resolution: int = 512
    density_hidden_dim: int = 64
    density_hidden_layers: int = 1
    geometry_feature_dim: int = 15
    color_hidden_dim: int = 64
    color_hidden_layers: int = 1
    direction_sh_degree: int = 4
    # Raw density offset: a fresh field has density exp(-7) ~ 1e-3, below the occupancy threshold of
    # a typical step, so space that the training has not yet reached is skipped rather than sampled.
    density_bias: float = -7.0

    # Feature branch (the release's language field): its own hash grid and MLP, positions
    # detached; two 12-level grids and a 256-wide MLP in the release, smaller here for the CPU.
    feature_num_levels: int = 8
    feature_features_per_level: int = 4
    feature_log2_table_size: int = 17
    feature_base_resolution: int = 16
    feature_max_resolution: int = 256
    feature_hidden_dim: int = 64
    feature_hidden_layers: int = 1
    feature_top_k: int = 24  # the feature is the weighted sum over the top-24 samples by weight
    # Of those, samples below this share of the ray's largest weight are not evaluated (together
    # they move the sum by at most top_k * this * |f|); saves most evaluations on a trained field.
    feature_min_weight: float = 1e-4

    # Ray marching and empty-space skipping.
    samples_per_diagonal: int = 256  # step = box diagonal / this
    occupancy_resolution: int = 128
    occupancy_update_every: int = 16
    occupancy_probe_fraction: float = 0.125  # share of empty cells re-measured per update
    occupancy_warmup_steps: int = 256  # with SceneInit points the grid keeps to them until then
    # A cell is skipped when one sample in it would have alpha below this: n skipped samples move a
    # pixel by at most about n * this.
    occupancy_alpha_threshold: float = 1e-4
    # Per-update decay of a cell's remembered density (Instant-NGP: 0.95); faster here so the few
    # hundred steps of a CPU run can empty a cell: a dense surface cell is still kept for ~10 updates.
    occupancy_decay: float = 0.5
    occupancy_dilation: int = 1
    occupancy_point_dilation: int = 1
    use_occupancy_grid: bool = True

    # Optimiser (Adam; the training loop sets eps = 1e-15).
    lr_encoding: float = 1e-2
    lr_network: float = 1e-2
    lr_feature: float = 1e-2

    compile: bool = True  # torch.compile the encodings; falls back to eager if compiling fails
    render_chunk: int = 8192  # rays per chunk when rendering a whole image
