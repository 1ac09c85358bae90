"""The run configuration's schema: one dataclass per section, with defaults, choices and domains.

Convention: every section is a dataclass with defaults, so an empty YAML file is a valid config; choices
are `Literal` annotations and numeric domains `representations.settings.setting`; `openhype.core.
config_loader` checks and loads them. `field` has one section per registered field kind
(`representations.registry`), each that kind's own config class, so a new kind brings its settings without
a change here; it is the one `MappedSection` (a section whose YAML form is not its attributes).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Literal

from openhype.core.errors import InputError
from representations.registry import field_config_class, registered_fields
from representations.settings import setting

Device = Literal["auto", "cpu", "cuda"]


@dataclasses.dataclass
class SynthConfig:
    """The procedural scene generator."""

    seed: int = setting(0, minimum=0)
    train_views: int = setting(48, minimum=1, maximum=10000)
    test_views: int = setting(12, minimum=1, maximum=10000)
    width: int = setting(192, minimum=8, maximum=4096)
    height: int = setting(144, minimum=8, maximum=4096)
    horizontal_fov_deg: float = setting(70.0, above=0, below=180)
    surface_points: int = setting(30000, minimum=1, maximum=10_000_000)  # coloured samples for splat initialisation
    object_point_share: float = setting(0.6, minimum=0, maximum=1)  # share on the furniture (the rest: floor, walls)
    # A prompt is listed in a test view when its region covers this share of the image's pixels
    # (28 px at 192x144), so the threshold scales with the resolution.
    min_prompt_area: float = setting(0.001, minimum=0, maximum=1)


@dataclasses.dataclass
class PreprocessConfig:
    """Masks, containment trees and crop features."""

    # Read the capture's images downscaled this many times: nerfstudio's images_N folders, or each image
    # resized on read without them (intrinsics divided by N; `openhype.core.data.loader`); the run keeps it
    # (RUN/run.json), so every stage reads that size.
    downscale_factor: int = setting(1, minimum=1, maximum=64)
    masks: Literal["gt", "classical", "sam"] = "gt"
    encoder: Literal["label", "openclip"] = "label"
    sam_checkpoint: str | None = None
    sam_model_type: Literal["vit_h", "vit_l", "vit_b"] = "vit_h"
    # SAM's automatic mask generator (segment-anything's defaults, tuned for ViT-H): a grid of
    # sam_points_per_side^2 point prompts; a mask is kept when its predicted IoU exceeds sam_pred_iou_thresh
    # and its stability score reaches sam_stability_score_thresh (lower both to keep more masks)
    sam_points_per_side: int = setting(32, minimum=1, maximum=1024)
    sam_pred_iou_thresh: float = setting(0.88, maximum=1)
    sam_stability_score_thresh: float = setting(0.95, maximum=1)
    openclip_model: str = setting("ViT-B-16", nonempty=True)
    openclip_checkpoint: str | None = None
    # Label encoder: how a mask's feature errs. iid: its own description plus noise drawn per mask
    # (`openhype.stages.encoders.label`); clip-like: its description mixed with what its crop contains,
    # plus noise shared by the view and per-mask noise (`openhype.stages.encoders.clip_like`).
    label_model: Literal["iid", "clip-like"] = "iid"
    # Label encoder: noise calibrated so the mean cosine similarity of a mask feature to its own
    # description is `label_target_similarity` (CLIP's image-text range; DESIGN.md, "The label encoder").
    label_target_similarity: float = setting(0.32, above=0, maximum=1)
    label_noise_sigma: float | None = setting(None, minimum=0)  # set to override the calibration
    label_noise_seed: int = setting(0, minimum=0)
    min_mask_pixels: int = setting(20, minimum=1)
    # The paper's noisy-view study: Gaussian noise of this sigma (per feature element, then re-normalised)
    # on the crop features of this share of the train views (drawn with `noisy_view_seed`).
    noisy_view_fraction: float = setting(0.0, minimum=0, maximum=1)
    noisy_view_sigma: float = setting(0.2, minimum=0)
    noisy_view_seed: int = setting(0, minimum=0)
    device: Device = "auto"  # where SAM and OpenCLIP run


@dataclasses.dataclass
class AutoencoderConfig:
    """The hyperbolic auto-encoder and its training (constants from the authors' release)."""

    hidden_dims: tuple[int, ...] = setting((512, 256, 128, 64), minimum=1, nonempty=True)
    latent_dim: int = setting(32, minimum=2)
    curvature: float = setting(1.0, above=0)
    temperature: float = setting(0.2, above=0)
    epochs: int = setting(300, minimum=1)
    images_per_batch: int = setting(10, minimum=1)
    lr: float = setting(2e-4, above=0)
    max_lr: float = setting(2e-3, above=0)
    weight_decay: float = setting(1e-4, minimum=0)
    div_factor: float = setting(10.0, above=0)
    final_div_factor: float = setting(1000.0, above=0)
    pct_start: float = setting(0.05, above=0, below=1)
    seed: int = setting(0, minimum=0)
    # which contrastive terms join the reconstruction loss: L_d + L_a (the paper), or one of them (the
    # paper's auto-encoder loss ablation)
    loss: Literal["distance_angle", "distance", "angle"] = "distance_angle"
    # weight of L_r at the boundary: a leaf mask's extrapolated target decodes to the mask
    # (`autoencoder_training.autoencoder_loss`); 0 is the paper's auto-encoder
    boundary_weight: float = setting(0.0, minimum=0)
    # which masks the boundary term reconstructs: the leaves (each a pixel's finest mask), or every mask
    # (every mask's target is what the field renders wherever it is a pixel's smallest mask, the room's
    # included: docs/results/stability.md)
    boundary_masks: Literal["leaves", "all"] = "leaves"
    # > 0: train also on every mask's feature projected onto this many leading principal directions of
    # the train features (`autoencoder_training.denoised_copies`), inputs like a region's features averaged
    # over views, which the consensus of features encodes; 0 is the paper's auto-encoder
    denoised_rank: int = setting(0, minimum=0)
    # train also on every train mask with its feature replaced by its track's mean (the masks matched across
    # views through the depth of the splat the scene's points initialise, as the consensus of features will
    # match them through the trained field's): the inputs the consensus encodes (`autoencoder_training.
    # track_copies`, docs/results/stability.md); false is the paper's auto-encoder
    track_copies: bool = False
    # the arithmetic training runs in: float32 amplifies the kernels' rounding (AVX2 against AVX-512, a
    # thread count) into another latent layout; float64 trains to nearly the same one on every CPU
    # (docs/results/stability.md); the stored model is float32 either way
    precision: Literal["float32", "float64"] = "float64"


class MappedSection:
    """A section whose YAML form is not its attributes: it reads and writes its own mapping, given the
    loader's section reader `section(cls, data, where)` and value writer `plain(value)`."""

    @classmethod
    def from_mapping(cls, data: dict, where: str, section: Callable[[type, dict, str], Any]) -> MappedSection:
        raise NotImplementedError

    def to_mapping(self, plain: Callable[[Any], Any]) -> dict:
        raise NotImplementedError


class FieldConfig(MappedSection):
    """Which scene representation, and the settings of every registered kind.

    `kind` names the field to train; `FieldConfig.of(kind)` is that kind's config dataclass. YAML layout:
    `field: {kind: splat, splat: {...}, nerf: {...}}`; a kind left out has its defaults.
    """

    def __init__(self, kind: str = "splat", **settings: Any):
        if kind not in registered_fields():
            raise InputError(f"field.kind: unknown {kind!r} (registered: {', '.join(registered_fields())})")
        self.kind = kind
        self._settings = {name: settings.get(name) or field_config_class(name)() for name in registered_fields()}

    def of(self, kind: str) -> Any:
        if kind not in self._settings:
            raise InputError(f"field.kind: unknown {kind!r} (registered: {', '.join(sorted(self._settings))})")
        return self._settings[kind]

    def replace(self, kind: str, **changes: Any) -> FieldConfig:
        """A copy with `changes` applied to `kind`'s settings."""
        other = FieldConfig(self.kind, **self._settings)
        other._settings[kind] = dataclasses.replace(self._settings[kind], **changes)
        return other

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FieldConfig) and (self.kind, self._settings) == (other.kind, other._settings)

    def __repr__(self) -> str:
        return f"FieldConfig(kind={self.kind!r}, {self._settings!r})"

    @classmethod
    def from_mapping(cls, data: dict, where: str, section: Callable[[type, dict, str], Any]) -> FieldConfig:
        names = set(registered_fields())
        unknown = sorted(set(data) - names - {"kind"})
        if unknown:
            raise InputError(f"{where}: unknown key {where}.{unknown[0]} (known: kind, {', '.join(sorted(names))})")
        kind = data.get("kind", "splat")
        if not isinstance(kind, str):
            raise InputError(f"{where}.kind: expected a string, got {kind!r}")
        settings = {name: section(field_config_class(name), data[name], f"{where}.{name}")
                    for name in names if name in data}
        return cls(kind, **settings)

    def to_mapping(self, plain: Callable[[Any], Any]) -> dict:
        return {"kind": self.kind, **{name: plain(value) for name, value in self._settings.items()}}


@dataclasses.dataclass
class TrainConfig:
    """The shared field-training loop (defaults sized for the demo on a 2-core CPU)."""

    steps: int = setting(1000, minimum=1)  # the splat's schedule (configs/nerf.yaml: the NeRF's 1500)
    feature_loss_weight: float = setting(0.05, minimum=0)
    # what a pixel is supervised with: its smallest mask's latent extrapolated to the boundary (the paper),
    # the latent itself (ablation), or the mask's encoder feature (the paper's CLIP row: the field then
    # renders D = the encoder's width and is queried without traversal)
    target: Literal["extrapolated", "latent", "clip"] = "extrapolated"
    # the per-pixel loss (`openhype.stages.supervision.pixel_loss`): tangent_mse (the default: quadratic in the
    # error, so a Gaussian seen by many views settles at their mean), geodesic (the paper's), angle_norm
    # (averages views in angle, keeps the norm), geodesic_at_radius (geodesic between the directions at
    # `reference_radius`). DESIGN.md ("Measured facts") has the comparison behind the default.
    feature_loss: Literal["geodesic", "tangent_mse", "angle_norm", "geodesic_at_radius"] = "tangent_mse"
    reference_radius: float = setting(1.0, above=0)
    # Multi-view consensus of the targets (`openhype.stages.supervision.matched_targets`; the default,
    # docs/results/consensus-of-features.md): after `consensus_at` of the steps (a third: the
    # splat's first resolution doubling, when its depth is good enough to match by) the field's depth matches
    # every train mask to
    # the masks of the other views that show the same region (`openhype.stages.mask_matching`: a symmetric overlap
    # of at least `consensus_overlap`, depths within `consensus_depth_tolerance`), and each target takes the
    # average direction of its matches' (`consensus_average`: mean, or the geometric median, robust to a
    # minority of noisy views); none: every view keeps its own target (the paper). `consensus_space`: what
    # is averaged: the masks' encoder features, then encoded again (the default: the encoder's noise is
    # independent per view in that space), or the targets themselves.
    # the target of a view's root (a mask containing every other mask of its view: what every pixel no
    # object covers renders): its extrapolated latent as every mask's (the paper), or the origin, the
    # hierarchy's most generic point (docs/results/layouts.md: an extrapolated root answers some prompt)
    root_target: Literal["extrapolated", "origin"] = "extrapolated"
    consensus: Literal["none", "matched"] = "matched"
    consensus_space: Literal["features", "targets"] = "features"
    consensus_average: Literal["mean", "median"] = "mean"
    # how the matched masks weigh in the average: uniform (each view alike), or area (by the mask's pixels in
    # its view: a view that sees the region fully counts more than one that sees it small or partly hidden)
    consensus_weight: Literal["uniform", "area"] = "uniform"
    # the share of the resolution at which the views' depth and masks are matched (0.5: a quarter of the
    # samples; 1: every pixel, which also matches the small masks that half resolution loses)
    consensus_match_scale: float = setting(0.5, above=0, maximum=1)
    # how many views each view is matched against: its k nearest (those that see most of it and it of them;
    # pairs grow linearly with the views), or 0: every other view (pairs grow with their square)
    consensus_neighbours: int = setting(8, minimum=0)
    # what each mask is averaged with: its track (the masks its matches chain into one region, at most one
    # per view, strongest match first: every view that shows the region, however far apart), or its direct
    # matches (the previous default, with every pair of views compared)
    consensus_sets: Literal["tracks", "matches"] = "tracks"
    consensus_at: float = setting(1 / 3, minimum=0, below=1)
    consensus_overlap: float = setting(0.5, above=0, maximum=1)
    consensus_depth_tolerance: float = setting(0.05, above=0)
    # Fields with Gaussians only (`representations.base.GaussianField`): the weight, relative to the feature
    # loss, of a per-Gaussian anchor sum_i w_i |f_i - t|² / D over the supervised pixels, whose minimiser is
    # the lift (each Gaussian's weighted mean of the targets it covers); 0: off (the blend alone is fitted).
    gaussian_anchor: float = setting(0.0, minimum=0)
    # Fields with Gaussians only: train colour and geometry alone (3 channels a step instead of 3 + D), then
    # match the masks through the trained depth (the consensus) and lift the targets onto the Gaussians. The
    # field then answers with its lifted features only: it renders them in place of its untrained feature
    # parameters (so query.path=pixels reads them too); query.gaussian_features=learned and target clip refused.
    rgb_only: bool = False
    checkpoint_every: int = setting(500, minimum=1)
    seed: int = setting(0, minimum=0)
    device: Device = "auto"  # auto: CUDA when available


@dataclasses.dataclass
class QueryConfig:
    """Geodesic traversal and the evaluation protocol."""

    steps: int = setting(20, minimum=1, maximum=1000)
    aggregation: Literal["softmax", "max", "mean", "sum"] = "softmax"
    negatives: Literal["stepwise", "aggregated", "none"] = "stepwise"  # where the canonical phrases enter
    # the evaluation protocol: openhype (aggregate, filters scaled to the image) or langsplat (LERF-OVS
    # practice: unscaled 30x30 / 7x7 filters, the step chosen by its highest smoothed relevancy)
    protocol: Literal["openhype", "langsplat"] = "openhype"
    canonical_phrases: tuple[str, ...] = setting(("object", "things", "stuff", "texture"), nonempty=True)
    relevancy_temperature: float = setting(10.0, above=0)
    threshold: float = setting(0.4, minimum=0, maximum=1)
    decode_batch: int = setting(65536, minimum=1)
    # decode each distinct feature once: tangent vectors equal on a grid of this side share a decode
    # (`openhype.query.engine`); exact: every pixel decoded on its own
    exact: bool = False
    quantum: float = setting(1e-4, above=0, maximum=1)
    # what a field with Gaussians answers per Gaussian (export, `query --gaussians`, the viewer, the 3D
    # metric): lifted (each Gaussian's weighted mean of the merged train targets it contributes to, made
    # after training; `openhype.stages.lifting`) or learned (its feature parameters, fitted only through the blend)
    gaussian_features: Literal["lifted", "learned"] = "lifted"
    # how a view is queried: pixels (decode the geodesic of every pixel's rendered feature: the exact path),
    # gaussians (a field with Gaussians only: each Gaussian's geodesic decoded once and cached in the run,
    # every prompt scored per Gaussian, its relevancy composited per view; `openhype.query.composited`), or
    # auto: gaussians for a field that has them, else pixels (docs/results/per-gaussian-features.md: within 1
    # point of the exact path over 3 seeds on two scenes, at a tenth of its time)
    path: Literal["auto", "pixels", "gaussians"] = "auto"
    # the Gaussian path decodes at most this many geodesics: more Gaussians than this are clustered into this
    # many centres (k-means of their features; `openhype.query.codebook`), so the cache is codebook x steps x
    # the feature width whatever the Gaussians' count (252 MB at 20 steps, F = 384); 0: every distinct feature
    codebook: int = setting(16384, minimum=0)
    # the most working memory (MB) the Gaussian path's scoring and compositing takes: relevancies are spread to
    # the Gaussians and composited, and prompts grouped, in groups that fit it; a bound, not a requirement
    # (a scene that needs less asks less; a machine with less left gets smaller groups)
    memory_mb: int = setting(2048, minimum=16)
    device: Device = "auto"  # auto: CUDA when available


@dataclasses.dataclass
class Config:
    """The whole run."""

    synth: SynthConfig = dataclasses.field(default_factory=SynthConfig)
    preprocess: PreprocessConfig = dataclasses.field(default_factory=PreprocessConfig)
    autoencoder: AutoencoderConfig = dataclasses.field(default_factory=AutoencoderConfig)
    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    query: QueryConfig = dataclasses.field(default_factory=QueryConfig)
