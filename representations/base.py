"""The scene-field interface every representation implements.

Conventions (stated once for the whole package):
- A `Camera` holds pinhole intrinsics (fx, fy, cx, cy in pixels, pixel centres at +0.5) and a
  camera-to-world 4x4 matrix in the OpenCV convention: x right, y down, z forward.
- Pixels are addressed by flat index `row * width + col`.
- A field renders `rgb (..., 3)`, a D-dimensional `feature (..., D)` (a plain vector: this package
  knows nothing of hyperbolic geometry), `depth (...)` (the expected camera z, 0 where nothing is hit;
  `Camera.points_at_depth` back-projects it) and `opacity (...)`. Without `pixels` the
  leading shape is `(H, W)`; with `pixels (P,)` it is `(P,)`.
- Fields are float32. Tensors a field makes follow the device of its parameters (and a camera's
  rays the device asked for), so one code path serves the CPU and CUDA.

A new representation is one new sub-package and one `FieldKind` entry in
`representations.registry.FIELD_REGISTRY` (or a `register_field` call): its builder, its config
dataclass, its exporter, and the settings of a smoke run.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Iterable
from typing import Any, ClassVar, Literal

import numpy as np
import torch


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera; `camera_to_world` (4, 4) is in the OpenCV convention."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    camera_to_world: torch.Tensor

    def __post_init__(self) -> None:
        c2w = torch.as_tensor(self.camera_to_world, dtype=torch.float32)
        if c2w.shape != (4, 4):
            raise ValueError(f"camera_to_world must be 4x4, got {tuple(c2w.shape)}")
        if not (self.fx > 0 and self.fy > 0 and self.width > 0 and self.height > 0):
            raise ValueError(
                f"invalid intrinsics fx={self.fx} fy={self.fy} width={self.width} height={self.height}"
            )
        object.__setattr__(self, "camera_to_world", c2w)

    @property
    def world_to_camera(self) -> torch.Tensor:
        """(4, 4) world-to-camera matrix (the inverse of a rigid pose)."""
        rotation = self.camera_to_world[:3, :3]
        translation = self.camera_to_world[:3, 3]
        w2c = torch.eye(4, dtype=self.camera_to_world.dtype)
        w2c[:3, :3] = rotation.T
        w2c[:3, 3] = -rotation.T @ translation
        return w2c

    @property
    def intrinsics(self) -> torch.Tensor:
        """(3, 3) matrix K."""
        return torch.tensor(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=torch.float32
        )

    def scaled(self, factor: float) -> Camera:
        """The same camera at `factor` times the resolution (coarse-to-fine training)."""
        width = max(1, int(round(self.width * factor)))
        height = max(1, int(round(self.height * factor)))
        sx, sy = width / self.width, height / self.height
        return Camera(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, width, height,
                      self.camera_to_world)

    def points_at_depth(self, depth: torch.Tensor, pixels: torch.Tensor | None = None) -> torch.Tensor:
        """(P, 3) world positions of `pixels` (P,) (default: every pixel, P = H*W) at camera z `depth` (P,)."""
        if pixels is None:
            pixels = torch.arange(self.width * self.height, device=depth.device)
        camera_to_world = self.camera_to_world.to(depth.device, depth.dtype)
        rows = torch.div(pixels, self.width, rounding_mode="floor").to(depth.dtype)
        cols = (pixels % self.width).to(depth.dtype)
        in_camera = torch.stack([(cols + 0.5 - self.cx) / self.fx * depth, (rows + 0.5 - self.cy) / self.fy * depth,
                                 depth], dim=-1)
        return in_camera @ camera_to_world[:3, :3].T + camera_to_world[:3, 3]

    def rays(self, pixels: torch.Tensor | None = None,
             device: torch.device | str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """World-space ray origins and unit directions, each (P, 3) (P = H*W without `pixels`), on
        `device` (default: that of `pixels`, else the CPU)."""
        if pixels is None:
            pixels = torch.arange(self.width * self.height, device=device)
        elif device is not None:
            pixels = pixels.to(device)
        camera_to_world = self.camera_to_world.to(pixels.device)
        rows = torch.div(pixels, self.width, rounding_mode="floor").to(torch.float32)
        cols = (pixels % self.width).to(torch.float32)
        x = (cols + 0.5 - self.cx) / self.fx
        y = (rows + 0.5 - self.cy) / self.fy
        directions_cam = torch.stack([x, y, torch.ones_like(x)], dim=-1)
        directions = directions_cam @ camera_to_world[:3, :3].T
        directions = directions / directions.norm(dim=-1, keepdim=True)
        origins = camera_to_world[:3, 3].expand_as(directions)
        return origins, directions


@dataclasses.dataclass
class SceneInit:
    """What a field is built from.

    bounds_min, bounds_max: (3,) axis-aligned scene box in world units.
    points: optional (N, 3) surface points (COLMAP points3D or synthetic surface samples).
    colors: optional (N, 3) in [0, 1], one per point.
    """

    bounds_min: torch.Tensor
    bounds_max: torch.Tensor
    points: torch.Tensor | None = None
    colors: torch.Tensor | None = None

    @property
    def scene_scale(self) -> float:
        """Half the diagonal of the scene box."""
        return float((self.bounds_max - self.bounds_min).norm() / 2)


@dataclasses.dataclass
class RenderOutput:
    """What `SceneField.render` returns; leading shape `(H, W)` or `(P,)`."""

    rgb: torch.Tensor
    feature: torch.Tensor
    depth: torch.Tensor
    opacity: torch.Tensor
    extras: dict[str, Any] = dataclasses.field(default_factory=dict)


class SceneField(torch.nn.Module, abc.ABC):
    """A 3D scene representation that renders colour and a D-dimensional feature per pixel.

    `rgb_loss` names the photometric loss its training views want: "l1_ssim" (0.8 L1 + 0.2 D-SSIM,
    for whole images, as 3DGS) or "mse" (for ray batches, as NeRF).
    """

    feature_dim: int
    rgb_loss: ClassVar[Literal["l1_ssim", "mse"]] = "l1_ssim"

    @property
    def device(self) -> torch.device:
        """Where the field's parameters live (the CPU for a field without parameters)."""
        for tensor in list(self.parameters()) + list(self.buffers()):
            return tensor.device
        return torch.device("cpu")

    @abc.abstractmethod
    def render(self, camera: Camera, pixels: torch.Tensor | None = None) -> RenderOutput:
        """Render `camera`; `pixels (P,)` flat indices select rays (all pixels when None)."""

    @abc.abstractmethod
    def param_groups(self) -> list[dict[str, Any]]:
        """Parameter groups (with their learning rates) for the optimiser."""

    def training_view(self, camera: Camera, step: int,
                      generator: torch.Generator) -> tuple[Camera, torch.Tensor | None]:
        """What one training step renders of `camera`: a (possibly down-scaled) camera and
        flat `pixels` (or None for the whole image). The default renders the full image; a NeRF
        samples a ray batch, a splat renders coarse-to-fine. The loop resizes targets to match."""
        return camera, None

    def render_rgb(self, camera: Camera, pixels: torch.Tensor | None = None) -> RenderOutput:
        """What a step of RGB-only training renders (`train.rgb_only`): `render` unless the field can leave
        its feature channels out (its `feature` is then empty)."""
        return self.render(camera, pixels)

    def before_backward(self, step: int, out: RenderOutput) -> None:
        """Called after `render` and before `loss.backward()` (e.g. to retain 2D-mean gradients)."""

    def after_backward(self, step: int, out: RenderOutput, optimizer: torch.optim.Optimizer | None = None) -> None:
        """Called after `loss.backward()` and before `optimizer.step()` (densify, prune, occupancy)."""


class GaussianField(SceneField):
    """The optional capability of a field made of N Gaussians (the splat): per-Gaussian features of its own.

    A field kind that has it says so in its `FieldKind` entry (`gaussians=True`); the rest of the project
    asks `has_gaussians(field)` (or the registry flag before a field exists), never for a class or kind
    name. Two per-Gaussian feature sets exist: the *learned* ones (the feature parameters the renderer
    composites: trained so that their blend is right, not to describe each Gaussian) and the *lifted*
    ones (`lift`): each Gaussian's weighted mean of the pixel values it contributes to over a set of views,
    f_i = sum_(v,p) w_i(v,p) x_v(p) / sum_(v,p) w_i(v,p), with w = alpha * T, the renderer's own compositing
    weights (the normalised transpose of the renderer, as LUDVIG and Occam's LGS lift 2D features);
    a Gaussian no weighted pixel sees gets the zero vector (the origin).
    """

    @property
    @abc.abstractmethod
    def num_gaussians(self) -> int:
        """N."""

    @abc.abstractmethod
    def learned_features(self) -> torch.Tensor:
        """(N, D) the feature parameters the renderer composites (detached)."""

    @abc.abstractmethod
    def splat_back(self, camera: Camera, values: torch.Tensor, visibility: bool = False
                   ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """The transpose of rendering: (H, W, C) values at `camera`'s pixels -> (N, C) sum over the pixels p
        of w_i(p) values(p), with w_i(p) Gaussian i's compositing weight at p (geometry as it is, no grad).
        With `visibility`, also `visibility(camera)` (N,) (from the same pass where the renderer can)."""

    @abc.abstractmethod
    def composite_values(self, camera: Camera, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Render per-Gaussian values (N, C) as the field renders its features: (H, W, C) sum_i w_i(p) values_i
        and the opacity (H, W) (no grad)."""

    def has_learned_features(self) -> bool:
        """Whether the feature parameters were trained (False: trained on RGB only or brought in from a file;
        `learned_features` then raises ValueError, and `render` composites the lifted features)."""
        return True

    def mark_features_untrained(self) -> None:
        """Record (in the field's state) that its feature parameters were never trained."""
        raise NotImplementedError(f"{type(self).__name__} cannot hold a field with untrained features")

    @abc.abstractmethod
    def visibility(self, camera: Camera) -> torch.Tensor:
        """(N,) each Gaussian's visibility in that view: its largest compositing weight alpha * T over `camera`'s
        pixels (0: it composites into none) (no grad)."""

    @abc.abstractmethod
    def lifted_features(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(features (N, D), weight (N,)) of the last `set_lifted_features`, or None (never lifted)."""

    @abc.abstractmethod
    def set_lifted_features(self, features: torch.Tensor, weight: torch.Tensor,
                            visibility: torch.Tensor | None = None) -> None:
        """Keep lifted features (N, D), their total weights (N,) and, when given, each Gaussian's largest
        alpha * T over the lifted views (N,) (kept with the field's state)."""

    @abc.abstractmethod
    def lifted_visibility(self) -> torch.Tensor | None:
        """(N,) the visibility of the last `set_lifted_features`, or None (not recorded)."""

    def per_gaussian_features(self, source: Literal["lifted", "learned"]) -> torch.Tensor:
        """(N, D) what the field answers per Gaussian: its lifted features or its learned ones; ValueError when
        lifted ones are asked of a field that was never lifted."""
        if source == "learned":
            return self.learned_features()
        lifted = self.lifted_features()
        if lifted is None:
            raise ValueError("the field holds no lifted features (trained before lifting existed)")
        return lifted[0]

    @torch.no_grad()
    def lift(self, views: Iterable[tuple[Camera, torch.Tensor, torch.Tensor]]
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Lift per-pixel values onto the Gaussians: `views` yields (camera, values (H, W, D), weight (H, W)) with
        weight 0 where a pixel has no value (1 where it has). Returns the weighted means (N, D), the total
        weights (N,) and each Gaussian's largest weight alpha * T over the views' pixels (N,; its visibility,
        `visibility`, from the same passes). A Gaussian that no weighted pixel sees (total 0) gets the zero
        vector: nothing describes it, and its learned feature (fitted only through blends it never took part
        in) is arbitrary, where the origin is the root every hierarchy shares. The result does not depend on
        the order of the views (a sum and a maximum)."""
        sums, largest = None, torch.zeros(self.num_gaussians, device=self.device)
        for camera, values, weight in views:
            stacked = torch.cat([values * weight[..., None], weight[..., None]], dim=-1).to(self.device)
            contribution, most = self.splat_back(camera, stacked, visibility=True)
            sums = contribution.double() if sums is None else sums + contribution.double()
            largest = torch.maximum(largest, most.to(largest.dtype))
        if sums is None:
            return (torch.zeros(self.num_gaussians, self.feature_dim, device=self.device),
                    torch.zeros(self.num_gaussians, device=self.device), largest)
        total = sums[:, -1]
        seen = total > 0
        means = sums[:, :-1] / torch.where(seen, total, torch.ones_like(total))[:, None]
        return torch.where(seen[:, None], means, torch.zeros_like(means)).float(), total.float(), largest


def has_gaussians(field: SceneField) -> bool:
    """Whether `field` has the `GaussianField` capability (per-Gaussian features, lifting, a Gaussian export)."""
    return isinstance(field, GaussianField)


@dataclasses.dataclass
class ExportOptions:
    """What a point export may choose: at most `max_points` points (fields that sample points) and the
    seed of that sampling; for a `GaussianField`, which per-Gaussian features it writes."""

    max_points: int = 50_000
    seed: int = 0
    gaussian_features: Literal["lifted", "learned"] = "lifted"  # which per-Gaussian features a Gaussian field writes


@dataclasses.dataclass
class ExportedPoints:
    """What a field exports for the PLY writer (`representations.ply`).

    table: the vertex table (a NumPy structured array: positions, colours, the features `f_hyp_*`);
    format: "3dgs" (viewers draw Gaussians) or "point_cloud"; comments: header lines that say what the
    points and their features are; feature_dim: D.
    """

    table: np.ndarray
    format: str
    comments: dict[str, str]
    feature_dim: int

    def __len__(self) -> int:
        return len(self.table)
