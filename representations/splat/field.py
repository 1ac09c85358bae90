"""The Gaussian-splat scene field ("splat" in the registry).

Convention: parameters are the raw Gaussians of `gaussians.py` in a ParameterDict `gaussians`
(first dimension N, which densification changes); `render` draws colour (view-dependent SH) and
the D feature channels in one rasteriser pass, plus the alpha-normalised expected depth (0 where
the opacity is 0) and the opacity. Background colour fills the transparent part of `rgb` only. It is a
`GaussianField`: besides its learned feature parameters it keeps lifted per-Gaussian features (buffers
`lifted` (N, D), `lift_weight` (N,) and `lift_visibility` (N,): each Gaussian's largest alpha * T over the
lifted views; empty until lifted) in its state, and whether its feature parameters
were trained at all (buffer `features_trained`: False for a splat trained on RGB only or brought in from a
file, which renders its lifted features in their place).
"""

from __future__ import annotations

import math
from typing import Any

import torch

from representations.base import Camera, GaussianField, RenderOutput, SceneInit
from representations.sh import sh_to_rgb
from representations.splat.config import SplatConfig
from representations.splat.gaussians import PARAMETER_NAMES, Gaussians, gaussians_from_points, random_points
from representations.splat.projection import project_gaussians
from representations.splat.rasterize import (
    band_projection,
    rasterize,
    rasterize_bands,
    rasterize_visibility,
    row_bands,
    uses_gsplat,
)
from representations.splat.strategy import DefaultStrategy


class SplatField(GaussianField):
    def __init__(self, config: SplatConfig, gaussians: Gaussians, scene_scale: float, *, adopt: bool = False) -> None:
        """`adopt`: the parameters are the tensors of `gaussians` themselves, which the caller hands over (an import of
        millions holds them once), not copies of them."""
        super().__init__()
        if gaussians.sh_degree != config.sh_degree or gaussians.features.shape[1] != config.feature_dim:
            raise ValueError("Gaussians do not match the config's sh_degree / feature_dim")
        if not (scene_scale > 0 and math.isfinite(scene_scale)):
            raise ValueError(f"scene scale must be positive and finite, got {scene_scale}")
        self.config = config
        self.feature_dim = config.feature_dim
        self.scene_scale = float(scene_scale)
        self.gaussians = torch.nn.ParameterDict({name: torch.nn.Parameter(tensor if adopt else tensor.clone())
                                                 for name, tensor in gaussians.as_dict().items()})
        self.strategy = DefaultStrategy.from_config(config.strategy)
        self.strategy_state = self.strategy.initialize_state(len(gaussians), self.scene_scale, config.seed,
                                                             self.gaussians["means"].device)
        self.register_buffer("lifted", torch.zeros(0, config.feature_dim))
        self.register_buffer("lift_weight", torch.zeros(0))
        self.register_buffer("lift_visibility", torch.zeros(0))
        self.register_buffer("features_trained", torch.tensor(True))
        self._features_trained = True  # the buffer's value on the host: reading a CUDA buffer per render syncs

    @property
    def num_gaussians(self) -> int:
        return self.gaussians["means"].shape[0]

    def to_gaussians(self, features: torch.Tensor | None = None) -> Gaussians:
        """The current Gaussians, detached, on the CPU (for export, the metrics, the viewer), with `features` (N, D)
        in place of the learned feature parameters when given (e.g. the lifted ones). A field on the CPU shares
        its tensors (read them, do not write them): a copy of 3M Gaussians would take another 1.1 GB."""
        copied = {name: p.detach().cpu() for name, p in self.gaussians.items()}
        if features is not None:
            if tuple(features.shape) != tuple(copied["features"].shape):
                raise ValueError(f"features must have shape {tuple(copied['features'].shape)}, "
                                 f"got {tuple(features.shape)}")
            copied["features"] = features.detach().cpu()
        return Gaussians(**copied)

    def learned_features(self) -> torch.Tensor:
        if not self.has_learned_features():
            raise ValueError("its feature parameters were never trained (trained on RGB only, or brought in "
                             "from a splat file): it answers with its lifted features")
        return self.gaussians["features"].detach()

    def has_learned_features(self) -> bool:
        return self._features_trained

    def mark_features_untrained(self) -> None:
        """Record that the feature parameters were never trained (RGB-only training, an imported splat)."""
        self.features_trained.fill_(False)
        self._features_trained = False

    def lifted_features(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        if self.lifted.shape[0] != self.num_gaussians or self.num_gaussians == 0:
            return None  # never lifted (or lifted before the Gaussians changed)
        return self.lifted, self.lift_weight

    def set_lifted_features(self, features: torch.Tensor, weight: torch.Tensor,
                            visibility: torch.Tensor | None = None) -> None:
        n, d = self.num_gaussians, self.feature_dim
        if tuple(features.shape) != (n, d) or tuple(weight.shape) != (n,):
            raise ValueError(f"lifted features must be ({n}, {d}) with weights ({n},), "
                             f"got {tuple(features.shape)} and {tuple(weight.shape)}")
        if visibility is not None and tuple(visibility.shape) != (n,):
            raise ValueError(f"visibility must be ({n},), got {tuple(visibility.shape)}")
        self.lifted = features.detach().to(self.lifted.device, torch.float32).clone()
        self.lift_weight = weight.detach().to(self.lift_weight.device, torch.float32).clone()
        self.lift_visibility = (self.lift_visibility[:0] if visibility is None else
                                visibility.detach().to(self.lift_visibility.device, torch.float32).clone())

    def lifted_visibility(self) -> torch.Tensor | None:
        if self.lifted_features() is None or self.lift_visibility.shape[0] != self.num_gaussians:
            return None  # never lifted, or lifted before visibility was recorded
        return self.lift_visibility

    def bands(self, camera: Camera) -> list[tuple[int, int] | None]:
        """The row ranges the image is composited in (`rasterize.row_bands`: each band's pair list bounded); [None]
        (the whole image) for a small image or under gsplat (which tiles; its visibility pass, on the torch path, is
        banded: `_view`). Sums, maxima and rows over the bands are exactly those of the whole image."""
        return self._view(camera)[1]

    def _view(self, camera: Camera, torch_path: bool = False
              ) -> tuple[dict[str, torch.Tensor] | None, list[tuple[int, int] | None]]:
        """One view's projection (detached; None where gsplat projects it itself) and its bands (`bands`), which all
        composite from that one projection: a view projects its N Gaussians once. `torch_path`: the pass runs on the
        torch path under any backend (the visibility: gsplat keeps no per-pair weights), so it is banded under
        gsplat too, its pair list on the GPU bounded as on the CPU."""
        device = self.device
        if not torch_path and uses_gsplat(self.config.backend, device):
            return None, [None]
        with torch.no_grad():
            projected = project_gaussians(*(tensor.detach() for tensor in self._activated()[:3]),
                                          camera.world_to_camera.to(device), camera.intrinsics.to(device),
                                          camera.width, camera.height)
        spans = row_bands(projected, camera.width, camera.height)
        return projected, ([None] if len(spans) == 1 else spans)

    @torch.no_grad()
    def visibility(self, camera: Camera) -> torch.Tensor:
        projected, bands = self._view(camera, torch_path=True)
        largest = None
        for rows in bands:
            weights = rasterize_visibility(*self._activated(), camera.world_to_camera.to(self.device),
                                           camera.intrinsics.to(self.device), camera.width, camera.height, rows,
                                           projected)
            largest = weights if largest is None else torch.maximum(largest, weights)
        return largest

    def _activated(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        g = self.gaussians
        return g["means"], g["quats"], torch.exp(g["log_scales"]), torch.sigmoid(g["opacity_logits"])

    @torch.no_grad()
    def composite_values(self, camera: Camera, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        device = self.gaussians["means"].device
        if values.ndim != 2 or values.shape[0] != self.num_gaussians:
            raise ValueError(f"composite_values: values must be ({self.num_gaussians}, C), got {tuple(values.shape)}")
        images, alphas = [], []
        projected, bands = self._view(camera)
        for rows in bands:
            image, alpha, _, _ = rasterize(*self._activated(), values.to(device, torch.float32),
                                           camera.world_to_camera.to(device), camera.intrinsics.to(device),
                                           camera.width, camera.height, backend=self.config.backend, rows=rows,
                                           projected=projected)
            images.append(image)
            alphas.append(alpha)
        return torch.cat(images), torch.cat(alphas)

    def splat_back(self, camera: Camera, values: torch.Tensor, visibility: bool = False
                   ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        # The gradient of <render(colours), values> with respect to the colours is sum_p w_i(p) values(p): one
        # backward pass of the rasteriser the field renders with (CPU or gsplat), the geometry detached; a sum
        # over pixels, so band by band (`bands`) it is the same. `visibility` comes from the same pair lists.
        device = self.gaussians["means"].device
        if values.shape[:2] != (camera.height, camera.width):
            raise ValueError(f"splat_back: values must be ({camera.height}, {camera.width}, C), "
                             f"got {tuple(values.shape)}")
        geometry = [tensor.detach() for tensor in self._activated()]
        # gsplat keeps no per-pair weights: under it the visibility is a pass of its own
        together = visibility and not uses_gsplat(self.config.backend, device)
        weighted = torch.zeros(self.num_gaussians, values.shape[-1], device=device)
        most = torch.zeros(self.num_gaussians, device=device) if together else None
        projected, bands = self._view(camera)
        for rows in bands:
            start, stop = rows or (0, camera.height)
            # a band composites its own Gaussians only (`band_projection`): its colours, gradient and visibility
            # are (M, ...), added into the N at their indices
            band, kept = (projected, None) if rows is None else band_projection(projected, rows, camera.height)
            own = geometry if kept is None else [tensor.index_select(0, kept) for tensor in geometry]
            with torch.enable_grad():
                colours = torch.zeros(own[0].shape[0], values.shape[-1], device=device, requires_grad=True)
                image, _, _, meta = rasterize(*own, colours, camera.world_to_camera.to(device),
                                              camera.intrinsics.to(device), camera.width, stop - start,
                                              backend=self.config.backend, visibility=together, projected=band)
                (part,) = torch.autograd.grad(image, colours, values[start:stop].to(device, image.dtype))
            if kept is None:
                weighted += part
                if together:
                    most = meta["visibility"]
            else:
                weighted.index_add_(0, kept, part)
                if together:
                    most.index_copy_(0, kept, torch.maximum(most.index_select(0, kept),
                                                            meta["visibility"].to(most.dtype)))
        if not visibility:
            return weighted
        return weighted, (most if together else self.visibility(camera))

    def render_rgb(self, camera: Camera, pixels: torch.Tensor | None = None) -> RenderOutput:
        return self.render(camera, pixels, features=False)

    def render(self, camera: Camera, pixels: torch.Tensor | None = None, *, features: bool = True,
               feature_energy: bool = False) -> RenderOutput:
        """Without `features` only colour is composited (3 channels instead of 3 + D; `feature` is then
        (H, W, 0)). With `feature_energy`, extras["feature_energy"] (H, W) (or (P,)) is sum_i w_i |f_i|² / D, the blend
        of the Gaussians' own squared feature norms: with the rendered feature F and opacity a it gives
        sum_i w_i |f_i - t|² / D = energy - 2 t.F / D + a |t|² / D, the per-Gaussian anchor of training."""
        if not isinstance(camera, Camera):
            raise TypeError(f"render needs a Camera, got {type(camera).__name__}")
        g = self.gaussians
        device = g["means"].device
        c2w = camera.camera_to_world.to(device)
        directions = g["means"] - c2w[:3, 3]
        coefficients = torch.cat([g["sh0"], g["shN"]], dim=1)
        rgb = sh_to_rgb(coefficients, directions, self.config.sh_degree)
        # a splat whose feature parameters were never trained renders its lifted features in their place
        values = g["features"] if self.has_learned_features() or self.lifted_features() is None else self.lifted
        parts = [rgb] + ([values] if features else []) + (
            [values.pow(2).mean(-1, keepdim=True)] if feature_energy else [])
        channels = torch.cat(parts, dim=-1)
        # every render is composited band by band from one projection, its pair lists bounded (`bands`); one that
        # trains projects with the geometry's graph and composites its bands again in the backward
        # (`rasterize_bands`), its meta the whole image's (densification reads it)
        geometry = None if self.config.features_move_geometry else 3
        view = (camera.world_to_camera.to(device), camera.intrinsics.to(device), camera.width, camera.height)
        if torch.is_grad_enabled() and not uses_gsplat(self.config.backend, device):
            projected = project_gaussians(*self._activated()[:3], *view)
            bands = row_bands(projected, camera.width, camera.height)
            if len(bands) > 1:
                image, alpha, depth, meta = rasterize_bands(*self._activated(), channels, *view, bands, projected,
                                                            geometry)
            else:
                image, alpha, depth, meta = rasterize(*self._activated(), channels, *view, geometry_channels=geometry,
                                                      projected=projected)
        else:
            projected, bands = (None, [None]) if torch.is_grad_enabled() else self._view(camera)
            pieces = [rasterize(*self._activated(), channels, *view, backend=self.config.backend,
                                geometry_channels=geometry, rows=rows, projected=projected) for rows in bands]
            image, alpha, depth = (torch.cat([piece[k] for piece in pieces]) for k in range(3))
            meta = pieces[0][3] if len(pieces) == 1 else {"bands": len(pieces)}
        background = torch.tensor(self.config.background, dtype=image.dtype, device=device)
        rgb_image = image[..., :3] + (1.0 - alpha)[..., None] * background
        expected_depth = torch.where(alpha > 1e-6, depth / alpha.clamp_min(1e-6), torch.zeros_like(depth))
        feature = image[..., 3:3 + (self.feature_dim if features else 0)]
        out = RenderOutput(rgb=rgb_image, feature=feature, depth=expected_depth, opacity=alpha,
                           extras={"meta": meta, "means2d": meta.get("means2d"), "radii": meta.get("radii")})
        if feature_energy:
            out.extras["feature_energy"] = image[..., -1]
        if pixels is not None:
            pixels = torch.as_tensor(pixels, device=device).long().reshape(-1)
            n_pixels = camera.width * camera.height
            if pixels.numel() and (pixels.min() < 0 or pixels.max() >= n_pixels):
                raise ValueError(f"pixels must be flat indices in [0, {n_pixels}), got range "
                                 f"[{int(pixels.min())}, {int(pixels.max())}]")
            for name in ("rgb", "feature", "depth", "opacity"):
                value = getattr(out, name)
                setattr(out, name, value.reshape(n_pixels, *value.shape[2:])[pixels])
            if feature_energy:
                out.extras["feature_energy"] = out.extras["feature_energy"].reshape(-1)[pixels]
        return out

    def param_groups(self) -> list[dict[str, Any]]:
        c = self.config
        rates = {"means": c.lr_means * self.scene_scale, "quats": c.lr_quats, "log_scales": c.lr_scales,
                 "opacity_logits": c.lr_opacities, "sh0": c.lr_sh0, "shN": c.lr_shN, "features": c.lr_features}
        return [{"params": [self.gaussians[name]], "lr": rates[name], "name": name} for name in PARAMETER_NAMES]

    def resolution_factor(self, step: int) -> float:
        """Coarse-to-fine: the fraction of the full resolution rendered at `step`."""
        c = self.config
        if c.c2f_double_every <= 0 or c.c2f_start_factor >= 1:
            return 1.0
        doublings = min(step // c.c2f_double_every, 64)  # capped: 2**64 already reaches full size
        return min(1.0, c.c2f_start_factor * 2.0**doublings)

    def training_view(self, camera: Camera, step: int, generator: torch.Generator) -> tuple[Camera, None]:
        factor = self.resolution_factor(step)
        return (camera.scaled(factor) if factor < 1.0 else camera), None

    def before_backward(self, step: int, out: RenderOutput) -> None:
        if self.config.densify:
            self.strategy.step_pre_backward(out.extras["meta"])

    def after_backward(self, step: int, out: RenderOutput, optimizer: torch.optim.Optimizer | None = None) -> None:
        if self.config.densify:
            self.strategy.step_post_backward(self.gaussians, optimizer, self.strategy_state, step,
                                             out.extras["meta"])
        if optimizer is not None:
            for group in optimizer.param_groups:
                if group.get("name") == "means":
                    group["lr"] = self.means_lr(step)
                elif group.get("name") == "features":
                    group["lr"] = self.features_lr(step)

    def features_lr(self, step: int) -> float:
        """Exponential decay from lr_features to lr_features_final over lr_features_decay_steps."""
        c = self.config
        if c.lr_features_final is None or c.lr_features == 0:
            return c.lr_features
        progress = min(max(step, 0) / c.lr_features_decay_steps, 1.0)
        return c.lr_features * (c.lr_features_final / c.lr_features) ** progress

    def means_lr(self, step: int) -> float:
        """Exponential decay from lr_means to lr_means_final (times the scene scale)."""
        c = self.config
        progress = min(max(step, 0) / max(c.lr_means_decay_steps, 1), 1.0)
        return self.scene_scale * c.lr_means * (c.lr_means_final / c.lr_means) ** progress

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        # The number of Gaussians changes in training: resize parameters and lift buffers to the checkpoint first.
        for name in PARAMETER_NAMES:
            value = state_dict.get(f"gaussians.{name}")
            if value is not None and value.shape != self.gaussians[name].shape:
                self.gaussians[name] = torch.nn.Parameter(torch.empty_like(value, device=self.gaussians[name].device))
        state_dict = dict(state_dict)
        for name in ("lifted", "lift_weight", "lift_visibility"):  # absent from fields saved before they existed
            value = state_dict.setdefault(name, getattr(self, name)[:0])
            setattr(self, name, torch.empty_like(value, device=getattr(self, name).device))
        state_dict.setdefault("features_trained", torch.tensor(True))  # fields saved before RGB-only training
        result = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self._features_trained = bool(self.features_trained)
        self.strategy_state = self.strategy.initialize_state(self.num_gaussians, self.scene_scale, self.config.seed,
                                                             self.gaussians["means"].device)
        return result


def build_splat_field(config: SplatConfig, init: SceneInit) -> SplatField:
    """A splat field initialised from `init.points` (or random points in the bounds)."""
    points, colors = init.points, init.colors
    if points is None:
        generator = torch.Generator().manual_seed(config.seed)
        points, colors = random_points(init.bounds_min, init.bounds_max, config.init_random_points, generator)
    gaussians = gaussians_from_points(torch.as_tensor(points), None if colors is None else torch.as_tensor(colors),
                                      config.sh_degree, config.feature_dim)
    return SplatField(config, gaussians, init.scene_scale)
