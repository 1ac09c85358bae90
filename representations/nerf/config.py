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
    color_hidden_layers: int = 2
    direction_sh_degree: int = 4
    density_bias: float = -1.0  # raw density offset: exp(-1) ~ 0.37 so a fresh field is thin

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

    # Ray marching and empty-space skipping.
    samples_per_diagonal: int = 512  # step = box diagonal / this
    occupancy_resolution: int = 64
    occupancy_update_every: int = 16
    occupancy_warmup_steps: int = 0  # with SceneInit points the grid starts from them until then
    occupancy_alpha_threshold: float = 1e-3
    occupancy_decay: float = 0.95
    occupancy_dilation: int = 1
    occupancy_point_dilation: int = 2
    use_occupancy_grid: bool = True

    # Optimiser (Adam; the training loop sets eps = 1e-15).
    lr_encoding: float = 1e-2
    lr_network: float = 1e-2
    lr_feature: float = 1e-2

    compile: bool = True  # torch.compile the encodings; falls back to eager if compiling fails
    render_chunk: int = 8192  # rays per chunk when rendering a whole image
