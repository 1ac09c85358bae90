"""The NeRF scene field: hash-grid radiance field plus a separate feature branch.

Convention: world positions are normalised to the unit cube of the scene box (SceneInit's box
grown by `bounds_margin`); rays are sampled on a fixed step (`occupancy.march_rays`) and volume
rendered (`rendering`). Outputs follow `representations.base`: rgb (..., 3) in [0, 1] on a black
background, feature (..., D), depth (...) (camera z of the expected termination: `render_rays` gives the
distance along the unit ray, `render` converts it; 0 where nothing is hit), opacity (...).

The feature is Σ w_i f_i over the top-K samples by weight, weights detached and not renormalised,
and the feature branch has its own encoding: the paper's language field, which cannot move the
geometry.
"""

from __future__ import annotations

from typing import Any

import torch

from representations.base import Camera, RenderOutput, SceneField, SceneInit
from representations.nerf.config import NerfConfig
from representations.nerf.encoding import HashGridEncoding
from representations.nerf.mlp import MLP, trunc_exp
from representations.nerf.occupancy import OccupancyGrid, march_rays
from representations.nerf.rendering import composite_packed, compute_weights, expected_depth, top_k_samples
from representations.sh import num_sh_bases, sh_basis


class NerfField(SceneField):
    """A radiance field with a D-dimensional feature branch; see the module docstring."""

    rgb_loss = "mse"  # trained on ray batches

    def __init__(self, config: NerfConfig, init: SceneInit):
        super().__init__()
        self.config = config
        self.feature_dim = config.feature_dim
        bounds_min = torch.as_tensor(init.bounds_min, dtype=torch.float32)
        bounds_max = torch.as_tensor(init.bounds_max, dtype=torch.float32)
        if not bool((bounds_max > bounds_min).all()):
            raise ValueError(f"empty scene box: min {bounds_min.tolist()} max {bounds_max.tolist()}")
        margin = config.bounds_margin * (bounds_max - bounds_min)
        self.register_buffer("aabb_min", bounds_min - margin)
        self.register_buffer("aabb_max", bounds_max + margin)
        self.step_size = float((self.aabb_max - self.aabb_min).norm()) / config.samples_per_diagonal

        self.position_encoding = HashGridEncoding(
            config.num_levels, config.features_per_level, config.log2_table_size,
            config.base_resolution, config.max_resolution, compile=config.compile)
        self.density_mlp = MLP(self.position_encoding.output_dim, config.density_hidden_dim,
                               config.density_hidden_layers, 1 + config.geometry_feature_dim)
        self.color_mlp = MLP(config.geometry_feature_dim + num_sh_bases(config.direction_sh_degree),
                             config.color_hidden_dim, config.color_hidden_layers, 3)
        self.feature_encoding = HashGridEncoding(
            config.feature_num_levels, config.feature_features_per_level, config.feature_log2_table_size,
            config.feature_base_resolution, config.feature_max_resolution, compile=config.compile)
        self.feature_mlp = MLP(self.feature_encoding.output_dim, config.feature_hidden_dim,
                               config.feature_hidden_layers, config.feature_dim)

        self.occupancy = OccupancyGrid(self.aabb_min, self.aabb_max, config.occupancy_resolution,
                                       config.occupancy_alpha_threshold, config.occupancy_decay,
                                       config.occupancy_dilation)
        self.seeded_from_points = init.points is not None and len(init.points) > 0
        if self.seeded_from_points and config.use_occupancy_grid:
            self.occupancy.mark_points(torch.as_tensor(init.points, dtype=torch.float32),
                                       config.occupancy_point_dilation)
        # Jitter and grid probes draw from the field's own generator: no global RNG state.
        self._generator = torch.Generator().manual_seed(config.seed)

    # -- networks ---------------------------------------------------------------------------
    def _unit(self, positions: torch.Tensor) -> torch.Tensor:
        """(N, 3) world -> (N, 3) in the unit cube of the box."""
        return (positions - self.aabb_min) / (self.aabb_max - self.aabb_min)

    def density(self, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3) world positions -> density (N,), geometry feature (N, geometry_feature_dim)."""
        hidden = self.density_mlp(self.position_encoding(self._unit(positions)))
        return trunc_exp(hidden[:, 0] + self.config.density_bias), hidden[:, 1:]

    def feature_at(self, positions: torch.Tensor) -> torch.Tensor:
        """(N, 3) world positions (no gradient to them) -> (N, D) feature vectors."""
        return self.feature_mlp(self.feature_encoding(self._unit(positions.detach())))

    # -- rendering --------------------------------------------------------------------------
    def render_rays(self, origins: torch.Tensor, directions: torch.Tensor) -> dict[str, torch.Tensor]:
        """origins, directions (R, 3) -> rgb (R, 3), feature (R, D), depth (R,), opacity (R,),
        samples (R,) (network evaluations per ray)."""
        num_rays = origins.shape[0]
        # Jitter only while training with gradients; a no-grad render is deterministic.
        if self.training and torch.is_grad_enabled():
            offset: torch.Tensor | float = torch.rand(num_rays, generator=self._generator).to(origins.device)
        else:
            offset = 0.5
        grid = self.occupancy if self.config.use_occupancy_grid else None
        samples = march_rays(origins, directions, grid, self.aabb_min, self.aabb_max,
                             self.step_size, self.config.near, offset)
        ray, sample = samples.mask.nonzero(as_tuple=True)
        positions = origins[ray] + directions[ray] * samples.t_mid[ray, sample].unsqueeze(-1)
        sigma, geometry = self.density(positions)
        # Samples of alpha below the cut-off are dropped, so skipping a cell whose samples all lie
        # below it (the grid's threshold is lower still) leaves the image exactly as it was.
        sigma = torch.where(sigma * self.step_size < self.config.render_alpha_cutoff, torch.zeros_like(sigma), sigma)
        view = sh_basis(directions, self.config.direction_sh_degree)[ray]  # once per ray
        colors = torch.sigmoid(self.color_mlp(torch.cat([geometry, view], dim=-1)))

        sigmas = torch.zeros_like(samples.t_mid).index_put((ray, sample), sigma)
        weights = compute_weights(sigmas, samples.deltas)                         # (R, S)
        rgb = composite_packed(weights[ray, sample], colors, ray, num_rays)
        opacity = weights.sum(dim=-1)
        depth = expected_depth(weights, samples.t_mid, opacity)

        top_weights, top_index = top_k_samples(weights, self.config.feature_top_k)   # (R, K)
        # Skip samples far below the ray's largest weight (relative, so a faint fresh field keeps
        # all of them); together they move the feature by at most top_k * feature_min_weight * |f|.
        chosen = (top_weights > 0) & (top_weights >= self.config.feature_min_weight * top_weights[:, :1])
        feature_ray = torch.arange(num_rays, device=origins.device).unsqueeze(-1).expand_as(top_index)[chosen]
        feature_t = samples.t_mid.gather(1, top_index)[chosen]
        feature_positions = origins[feature_ray] + directions[feature_ray] * feature_t.unsqueeze(-1)
        feature = composite_packed(top_weights[chosen], self.feature_at(feature_positions),
                                   feature_ray, num_rays)
        return {"rgb": rgb, "feature": feature, "depth": depth, "opacity": opacity,
                "samples": samples.mask.sum(dim=-1)}

    def render(self, camera: Camera, pixels: torch.Tensor | None = None) -> RenderOutput:
        """Rays of `pixels (P,)` -> (P, ...) outputs; `pixels=None` renders the image in chunks
        of `render_chunk` rays -> (H, W, ...)."""
        origins, directions = camera.rays(pixels)
        origins, directions = origins.to(self.aabb_min), directions.to(self.aabb_min)
        # distance along the unit ray -> camera z: times the cosine to the optical axis
        z_per_distance = directions @ camera.camera_to_world[:3, 2].to(directions)
        if pixels is not None:
            return _to_output(self.render_rays(origins, directions), None, z_per_distance)
        chunk = self.config.render_chunk
        parts = [self.render_rays(origins[i:i + chunk], directions[i:i + chunk])
                 for i in range(0, origins.shape[0], chunk)]
        merged = {key: torch.cat([part[key] for part in parts]) for key in parts[0]}
        return _to_output(merged, (camera.height, camera.width), z_per_distance)

    # -- training hooks ---------------------------------------------------------------------
    def param_groups(self) -> list[dict[str, Any]]:
        c = self.config
        return [
            {"name": "position_encoding", "params": list(self.position_encoding.parameters()), "lr": c.lr_encoding},
            {"name": "radiance_mlps", "params": list(self.density_mlp.parameters()) + list(self.color_mlp.parameters()),
             "lr": c.lr_network},
            {"name": "feature_branch", "params": list(self.feature_encoding.parameters())
             + list(self.feature_mlp.parameters()), "lr": c.lr_feature},
        ]

    def training_view(self, camera: Camera, step: int, generator: torch.Generator) -> tuple[Camera, torch.Tensor]:
        """A random batch of `rays_per_batch` flat pixel indices of the full-resolution camera."""
        pixels = torch.randint(0, camera.width * camera.height, (self.config.rays_per_batch,),
                               generator=generator)
        return camera, pixels

    def feature_lr(self, step: int) -> float:
        """Exponential decay from lr_feature to lr_feature_final over lr_feature_decay_steps."""
        c = self.config
        if c.lr_feature_final is None:
            return c.lr_feature
        progress = min(max(step, 0) / c.lr_feature_decay_steps, 1.0)
        return c.lr_feature * (c.lr_feature_final / c.lr_feature) ** progress

    def after_backward(self, step: int, out: RenderOutput, optimizer: torch.optim.Optimizer | None = None) -> None:
        """Set the feature branch's rate; refresh the occupancy grid every `occupancy_update_every` steps
        (after the warm-up that a grid seeded from SceneInit points keeps)."""
        c = self.config
        if optimizer is not None:
            for group in optimizer.param_groups:
                if group.get("name") == "feature_branch":
                    group["lr"] = self.feature_lr(step)
        if not c.use_occupancy_grid or (step + 1) % c.occupancy_update_every != 0:
            return
        if self.seeded_from_points and step < c.occupancy_warmup_steps:
            return
        self.update_occupancy()

    @torch.no_grad()
    def update_occupancy(self) -> None:
        """Measure the current density in every grid cell and refresh the occupied set."""
        self.occupancy.update(lambda x: self.density(x)[0], self.step_size, self._generator,
                              self.config.occupancy_probe_fraction,
                              points_per_cell=self.config.occupancy_points_per_cell)


def _to_output(values: dict[str, torch.Tensor], image_shape: tuple[int, int] | None,
               z_per_distance: torch.Tensor) -> RenderOutput:
    values = {**values, "depth": values["depth"] * z_per_distance}
    if image_shape is not None:
        values = {key: value.reshape(*image_shape, *value.shape[1:]) for key, value in values.items()}
    return RenderOutput(rgb=values["rgb"], feature=values["feature"], depth=values["depth"],
                        opacity=values["opacity"], extras={"samples_per_ray": values["samples"]})


def build_nerf_field(config: NerfConfig, init: SceneInit) -> NerfField:
    """The registry's builder for kind "nerf"."""
    return NerfField(config, init)
