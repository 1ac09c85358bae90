"""Run configuration: YAML files loaded into nested dataclasses.

Convention: every section is a dataclass with defaults, so an empty YAML file is a valid config.
An unknown key (in a file or in `--set section.key=value`) is an error that names the key. Values of
`--set` are parsed as YAML scalars/lists and checked against the field's type. Every run writes its
resolved config as `RUN/config.yaml` (see `openhype.run_dir`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from openhype.errors import InputError
from representations.nerf.config import NerfConfig
from representations.splat.config import SplatConfig


@dataclasses.dataclass
class SynthConfig:
    """The procedural scene generator."""

    seed: int = 0
    train_views: int = 48
    test_views: int = 12
    width: int = 192
    height: int = 144
    horizontal_fov_deg: float = 70.0
    surface_points: int = 30000  # coloured surface samples for splat initialisation
    object_point_share: float = 0.6  # share of them on the furniture (the rest on floor and walls)
    # A prompt is listed in a test view when its region covers this share of the image's pixels
    # (28 px at 192x144), so the threshold scales with the resolution.
    min_prompt_area: float = 0.001


@dataclasses.dataclass
class PreprocessConfig:
    """Masks, containment trees and crop features."""

    masks: str = "gt"  # gt | classical | sam
    encoder: str = "label"  # label | openclip
    sam_checkpoint: str | None = None
    sam_model_type: str = "vit_h"
    openclip_model: str = "ViT-B-16"
    openclip_checkpoint: str | None = None
    # Label encoder: noise calibrated so the mean cosine similarity of a mask feature to its own
    # description is `label_target_similarity` (CLIP's image-text range; see DESIGN.md).
    label_target_similarity: float = 0.32
    label_noise_sigma: float | None = None  # set to override the calibration
    label_noise_seed: int = 0
    min_mask_pixels: int = 20
    device: str = "auto"  # auto | cpu | cuda: where OpenCLIP runs


@dataclasses.dataclass
class AutoencoderConfig:
    """The hyperbolic auto-encoder and its training (constants from the authors' release)."""

    hidden_dims: tuple[int, ...] = (512, 256, 128, 64)
    latent_dim: int = 32
    curvature: float = 1.0
    temperature: float = 0.2
    epochs: int = 300
    images_per_batch: int = 10
    lr: float = 2e-4
    max_lr: float = 2e-3
    weight_decay: float = 1e-4
    div_factor: float = 10.0
    final_div_factor: float = 1000.0
    pct_start: float = 0.05
    seed: int = 0


@dataclasses.dataclass
class FieldConfig:
    """Which scene representation, and the settings of each."""

    kind: str = "splat"  # any registered field: splat | nerf
    splat: SplatConfig = dataclasses.field(default_factory=SplatConfig)
    nerf: NerfConfig = dataclasses.field(default_factory=NerfConfig)


@dataclasses.dataclass
class TrainConfig:
    """The shared field-training loop (defaults sized for the demo on a 2-core CPU)."""

    steps: int = 1500
    feature_loss_weight: float = 0.05
    target: str = "extrapolated"  # extrapolated | latent (ablation: no extrapolation)
    feature_loss: str = "geodesic"  # geodesic | tangent_mse (ablation)
    checkpoint_every: int = 500
    seed: int = 0


@dataclasses.dataclass
class QueryConfig:
    """Geodesic traversal and the evaluation protocol."""

    steps: int = 20
    aggregation: str = "softmax"  # softmax | max | mean | sum
    canonical_phrases: tuple[str, ...] = ("object", "things", "stuff", "texture")
    relevancy_temperature: float = 10.0
    threshold: float = 0.4
    decode_batch: int = 65536


@dataclasses.dataclass
class Config:
    """The whole run."""

    synth: SynthConfig = dataclasses.field(default_factory=SynthConfig)
    preprocess: PreprocessConfig = dataclasses.field(default_factory=PreprocessConfig)
    autoencoder: AutoencoderConfig = dataclasses.field(default_factory=AutoencoderConfig)
    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    query: QueryConfig = dataclasses.field(default_factory=QueryConfig)


def _float_from_text(text: str, where: str) -> float:
    """YAML 1.1 (PyYAML) reads 3e-2 without a dot as a string; such a number is still a number."""
    try:
        number = float(text)
    except ValueError:
        raise InputError(f"{where}: expected a number, got {text!r}") from None
    if math.isnan(number):
        raise InputError(f"{where}: expected a number, got {text!r}")
    return number


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Check `value` against a field annotation, converting lists to tuples and ints to floats."""
    origin = typing.get_origin(annotation)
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
        item_type = args[0] if args else Any
        return tuple(_coerce(item, item_type, where) for item in value)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise InputError(f"{where}: expected a mapping, got {value!r}")
        return _from_dict(annotation, value, where)
    if annotation is float:
        if isinstance(value, str):
            value = _float_from_text(value, where)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}: expected a number, got {value!r}")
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
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise InputError(f"{where}: unknown key {where + '.' if where else ''}{unknown[0]} "
                         f"(known: {', '.join(sorted(names))})")
    base = cls()
    kwargs = {}
    for name in names:
        if name in data:
            kwargs[name] = _coerce(data[name], hints[name], f"{where}.{name}" if where else name)
        else:
            kwargs[name] = getattr(base, name)
    return cls(**kwargs)


def section_from_dict(cls: type, data: dict, where: str = "") -> Any:
    """One config dataclass (a section) from a mapping, checked like a whole config."""
    return _from_dict(cls, data, where)


def config_from_dict(data: dict | None) -> Config:
    """A `Config` from nested mappings; unknown keys raise `InputError`."""
    return _from_dict(Config, data or {}, "")


def to_dict(config: Any) -> dict:
    """Nested plain mappings (tuples as lists), ready for YAML."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    return plain(config)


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
        try:
            node[parts[-1]] = yaml.safe_load(raw)
        except yaml.YAMLError as error:
            raise InputError(f"--set {item!r}: cannot parse value ({error})") from None
    return data


def load_config(path: str | Path | None = None, overrides: list[str] | None = None,
                base: dict | None = None) -> Config:
    """Resolve a config: defaults < `base` mapping < YAML file at `path` < `overrides`."""
    data: dict = to_dict(Config()) if base is None else base
    if path is not None:
        path = Path(path)
        try:
            loaded = yaml.safe_load(path.read_text())
        except FileNotFoundError:
            raise InputError(f"{path}: config file not found") from None
        except yaml.YAMLError as error:
            raise InputError(f"{path}: not valid YAML ({error})") from None
        if loaded is not None and not isinstance(loaded, dict):
            raise InputError(f"{path}: the top level must be a mapping")
        data = merge_mappings(data, loaded or {})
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
