"""Run configuration: YAML files loaded into nested dataclasses, checked completely when loaded.

Convention: every section is a dataclass with defaults, so an empty YAML file is a valid config.
Loading checks every value before any work starts, with one message naming the key, the value and
what is allowed: an unknown key or a duplicate YAML key; a value of the wrong type; a choice outside its
`Literal`; a number outside its declared domain (`representations.settings.setting`); a non-finite
float (always refused). Values of `--set` are parsed as YAML scalars/lists. `field` has one section per
registered field kind (`representations.base.FIELD_REGISTRY`), each that kind's own config class, so a
new kind brings its settings without a change here. Only valid configs are written (`RUN/config.yaml`
by the run store).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal

import yaml

from openhype.errors import InputError
from representations.registry import field_config_class, registered_fields
from representations.settings import describe, setting, violates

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

    masks: Literal["gt", "classical", "sam"] = "gt"
    encoder: Literal["label", "openclip"] = "label"
    sam_checkpoint: str | None = None
    sam_model_type: Literal["vit_h", "vit_l", "vit_b"] = "vit_h"
    openclip_model: str = setting("ViT-B-16", nonempty=True)
    openclip_checkpoint: str | None = None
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
    device: Device = "auto"  # where OpenCLIP runs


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


class FieldConfig:
    """Which scene representation, and the settings of every registered kind.

    `kind` names the field to train; `FieldConfig.of(kind)` (or the attribute `field.splat`,
    `field.nerf`, ...) is that kind's config dataclass. YAML layout: `field: {kind: splat, splat: {...},
    nerf: {...}}`; a kind left out has its defaults.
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

    def __getattr__(self, name: str) -> Any:
        settings = self.__dict__.get("_settings", {})
        if name in settings:
            return settings[name]
        raise AttributeError(name)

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
    def from_mapping(cls, data: dict, where: str) -> FieldConfig:
        names = set(registered_fields())
        unknown = sorted(set(data) - names - {"kind"})
        if unknown:
            raise InputError(f"{where}: unknown key {where}.{unknown[0]} (known: kind, {', '.join(sorted(names))})")
        kind = _coerce(data.get("kind", "splat"), str, f"{where}.kind")
        settings = {name: _from_dict(field_config_class(name), data[name], f"{where}.{name}")
                    for name in names if name in data}
        return cls(kind, **settings)

    def to_mapping(self) -> dict:
        return {"kind": self.kind, **{name: to_dict(value) for name, value in self._settings.items()}}


@dataclasses.dataclass
class TrainConfig:
    """The shared field-training loop (defaults sized for the demo on a 2-core CPU)."""

    steps: int = setting(1000, minimum=1)  # the splat's schedule (configs/nerf.yaml: the NeRF's 1500)
    feature_loss_weight: float = setting(0.05, minimum=0)
    # what a pixel is supervised with: its smallest mask's latent extrapolated to the boundary (the paper),
    # the latent itself (ablation), or the mask's encoder feature (the paper's CLIP row: the field then
    # renders D = the encoder's width and is queried without traversal)
    target: Literal["extrapolated", "latent", "clip"] = "extrapolated"
    # the per-pixel loss (`openhype.supervision.pixel_loss`): tangent_mse (the default: quadratic in the
    # error, so a Gaussian seen by many views settles at their mean), geodesic (the paper's), angle_norm
    # (averages views in angle, keeps the norm), geodesic_at_radius (geodesic between the directions at
    # `reference_radius`). DESIGN.md ("Measured facts") has the comparison behind the default.
    feature_loss: Literal["geodesic", "tangent_mse", "angle_norm", "geodesic_at_radius"] = "tangent_mse"
    reference_radius: float = setting(1.0, above=0)
    # Multi-view consensus of the targets (`openhype.supervision.matched_targets`; the default, README "3D
    # field vs 2D baseline"): after `consensus_at` of the steps (a third: the splat's first resolution
    # doubling, when its depth is good enough to match by) the field's depth matches every train mask to
    # the masks of the other views that show the same region (`openhype.mask_matching`: a symmetric overlap
    # of at least `consensus_overlap`, depths within `consensus_depth_tolerance`), and each target takes the
    # average direction of its matches' (`consensus_average`: mean, or the geometric median, robust to a
    # minority of noisy views); none: every view keeps its own target (the paper). `consensus_space`: what
    # is averaged: the masks' encoder features, then encoded again (the default: the encoder's noise is
    # independent per view in that space), or the targets themselves.
    consensus: Literal["none", "matched"] = "matched"
    consensus_space: Literal["features", "targets"] = "features"
    consensus_average: Literal["mean", "median"] = "mean"
    consensus_at: float = setting(1 / 3, minimum=0, below=1)
    consensus_overlap: float = setting(0.5, above=0, maximum=1)
    consensus_depth_tolerance: float = setting(0.05, above=0)
    # Fields with Gaussians only (`representations.base.GaussianField`): the weight, relative to the feature
    # loss, of a per-Gaussian anchor sum_i w_i |f_i - t|² / D over the supervised pixels, whose minimiser is
    # the lift (each Gaussian's weighted mean of the targets it covers); 0: off (the blend alone is fitted).
    gaussian_anchor: float = setting(0.0, minimum=0)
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
    # (`openhype.query`); exact: every pixel decoded on its own
    exact: bool = False
    quantum: float = setting(1e-4, above=0, maximum=1)
    # what a field with Gaussians answers per Gaussian (export, `query --gaussians`, the viewer, the 3D
    # metric): lifted (each Gaussian's weighted mean of the merged train targets it contributes to, made
    # after training; `openhype.lifting`) or learned (its feature parameters, fitted only through the blend)
    gaussian_features: Literal["lifted", "learned"] = "lifted"
    # how a view is queried: pixels (decode the geodesic of every pixel's rendered feature: the exact path),
    # gaussians (a field with Gaussians only: each Gaussian's geodesic decoded once and cached in the run,
    # every prompt scored per Gaussian, its relevancy composited per view; `openhype.composited_query`), or
    # auto: gaussians for a field that has them, else pixels (docs/results/per-gaussian-features.md: within 1
    # point of the exact path over 3 seeds on two scenes, at a tenth of its time)
    path: Literal["auto", "pixels", "gaussians"] = "auto"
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


# ------------------------------------------------------------------------------------- checking
def _float_from_text(text: str, where: str) -> float:
    """YAML 1.1 (PyYAML) reads 3e-2 without a dot as a string; such a number is still a number."""
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{where}: expected a number, got {text!r}") from None


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Check `value` against a field annotation, converting lists to tuples and ints to floats."""
    origin = typing.get_origin(annotation)
    if origin is Literal:
        choices = typing.get_args(annotation)
        if value not in choices:
            raise InputError(f"{where}: {value!r} is not one of {', '.join(map(str, choices))}")
        return value
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(annotation)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, where)
            except InputError as error:
                errors.append(str(error))
        raise InputError(errors[0] if errors else f"{where}: invalid value {value!r}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise InputError(f"{where}: expected a list, got {value!r}")
        args = typing.get_args(annotation)
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = [args[0]] * len(value)
        elif args:
            if len(value) != len(args):
                raise InputError(f"{where}: expected a list of {len(args)} values, got {value!r}")
            item_types = list(args)
        else:
            item_types = [Any] * len(value)
        return tuple(_coerce(item, item_type, where) for item, item_type in zip(value, item_types))
    if annotation is FieldConfig:
        if not isinstance(value, dict):
            raise InputError(f"{where}: expected a mapping, got {value!r}")
        return FieldConfig.from_mapping(value, where)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise InputError(f"{where}: expected a mapping, got {value!r}")
        return _from_dict(annotation, value, where)
    if annotation is float:
        if isinstance(value, str):
            value = _float_from_text(value, where)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise InputError(f"{where}: {value!r} is not allowed (a finite number is needed)")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{where}: expected an integer, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise InputError(f"{where}: expected true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise InputError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def _from_dict(cls: type, data: dict, where: str) -> Any:
    if not isinstance(data, dict):
        raise InputError(f"{where or 'config'}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise InputError(f"{where or 'config'}: unknown key {where + '.' if where else ''}{unknown[0]} "
                         f"(known: {', '.join(sorted(fields))})")
    base = cls()
    kwargs = {}
    for name, field in fields.items():
        key = f"{where}.{name}" if where else name
        if name not in data:
            kwargs[name] = getattr(base, name)
            continue
        value = _coerce(data[name], hints[name], key)
        domain = field.metadata.get("domain")
        if domain and value is not None and violates(value, domain):
            raise InputError(f"{key}: {data[name]!r} is out of range (allowed: {describe(domain)})")
        kwargs[name] = value
    return cls(**kwargs)


def section_from_dict(cls: type, data: dict, where: str = "") -> Any:
    """One config dataclass (a section) from a mapping, checked like a whole config."""
    return _from_dict(cls, data, where)


def config_from_dict(data: dict | None) -> Config:
    """A `Config` from nested mappings; anything invalid raises `InputError` naming the key."""
    return _from_dict(Config, data or {}, "")


def to_dict(config: Any) -> dict:
    """Nested plain mappings (tuples as lists), ready for YAML."""

    def plain(value: Any) -> Any:
        if isinstance(value, FieldConfig):
            return value.to_mapping()
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    return plain(config)


def changed_settings(config: Config) -> dict[str, Any]:
    """The dotted keys of `config` whose values differ from the defaults, with their values (what a
    table of results must name to be read right, e.g. {"preprocess.masks": "classical"})."""

    def flat(mapping: dict, prefix: str = "") -> dict[str, Any]:
        items: dict[str, Any] = {}
        for key, value in mapping.items():
            if isinstance(value, dict):
                items.update(flat(value, f"{prefix}{key}."))
            else:
                items[f"{prefix}{key}"] = value
        return items

    defaults = flat(to_dict(Config()))
    return {key: value for key, value in flat(to_dict(config)).items() if key not in defaults or defaults[key] != value}


# ---------------------------------------------------------------------------------------- YAML
class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, but a key given twice in one mapping is an error (not the last one wins), and an
    alias is refused where it stands: nested aliases expand without bound ("billion laughs"), and a config
    has no use for them."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, f"an alias (*{event.anchor}): a config takes no aliases",
                                              event.start_mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text: str, where: str) -> Any:
    """YAML text -> Python values; `InputError` naming `where` when it is not valid YAML."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as error:
        raise InputError(f"{where}: not valid YAML ({' '.join(str(error).split())})") from None


def read_yaml_file(path: str | Path) -> dict:
    """A YAML file whose top level is a mapping (empty file: {}); `InputError` naming the file otherwise."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a config file")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except OSError as error:
        raise InputError(f"{path}: cannot read ({error.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (a YAML config is UTF-8 text)") from None
    loaded = parse_yaml(text, str(path))
    if loaded is not None and not isinstance(loaded, dict):
        raise InputError(f"{path}: the top level must be a mapping of sections, got {type(loaded).__name__}")
    return loaded or {}


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Apply `key.path=value` strings to nested mappings (values parsed as YAML)."""
    for item in overrides:
        if "=" not in item:
            raise InputError(f"--set {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise InputError(f"--set {item!r}: empty key")
        node = data
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise InputError(f"--set {item!r}: {part} is not a section")
        node[parts[-1]] = parse_yaml(raw, f"--set {item!r}")
    return data


def load_config(path: str | Path | None = None, overrides: list[str] | None = None,
                base: dict | None = None) -> Config:
    """Resolve a config: defaults < `base` mapping < YAML file at `path` < `overrides`."""
    data: dict = to_dict(Config()) if base is None else base
    if path is not None:
        data = merge_mappings(data, read_yaml_file(path))
    data = apply_overrides(data, list(overrides or []))
    return config_from_dict(data)


def merge_mappings(base: dict, update: dict) -> dict:
    merged = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge_mappings(merged[key], value)
        else:
            merged[key] = value
    return merged


def dump_config(config: Config) -> str:
    """The resolved config as YAML text."""
    return yaml.safe_dump(to_dict(config), sort_keys=False)
