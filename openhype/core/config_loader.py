"""Checking and loading the run configuration (`openhype.core.config`'s schema): YAML and `--set` in, a
checked `Config` out, and back to plain mappings and YAML.

Convention: loading checks every value before any work starts, with one message naming the key, the value
and what is allowed: an unknown key or a duplicate YAML key; an alias (refused: nested aliases expand
without bound); a value of the wrong type; a choice outside its `Literal`; a number outside its declared
domain (`representations.settings.setting`); a non-finite float (always refused). Values of `--set` are
parsed as YAML scalars and lists. Only valid configs are written (`RUN/config.yaml`, by the run store).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal

import yaml

from openhype.core.config import Config, MappedSection
from openhype.core.errors import InputError
from representations.settings import describe, violates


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
    if isinstance(annotation, type) and issubclass(annotation, MappedSection):
        if not isinstance(value, dict):
            raise InputError(f"{where}: expected a mapping, got {value!r}")
        return annotation.from_mapping(value, where, _from_dict)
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
        if isinstance(value, MappedSection):
            return value.to_mapping(plain)
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    return plain(config)


# Settings added after artifacts were keyed by them, each at the value that makes what was made before it
# existed (the default, except `autoencoder.precision`, whose default changed to float64): at that value
# a setting is left out of the keys (`keyed_settings`), so those artifacts stay current.
EARLIER_VALUES = {"preprocess": {"label_model": "iid", "downscale_factor": 1, "sam_points_per_side": 32,
                                 "sam_pred_iou_thresh": 0.88, "sam_stability_score_thresh": 0.95},
                  "autoencoder": {"loss": "distance_angle", "boundary_weight": 0.0, "boundary_masks": "leaves",
                                  "denoised_rank": 0, "precision": "float32", "track_copies": False},
                  "train": {"consensus_weight": "uniform", "consensus_match_scale": 0.5, "rgb_only": False,
                            "root_target": "extrapolated"}}
_ABSENT = object()


def keyed_settings(values: dict, section: str) -> dict:
    """A section's settings `values` (name -> plain value) as artifacts are keyed by them: those of
    `EARLIER_VALUES[section]` that hold their earlier value left out."""
    earlier = EARLIER_VALUES.get(section, {})
    return {key: value for key, value in values.items() if earlier.get(key, _ABSENT) != value}


def keyed_dict(config: Config) -> dict:
    """`to_dict(config)` as artifacts are keyed by it (`keyed_settings` of every section)."""
    return {name: keyed_settings(values, name) if isinstance(values, dict) else values
            for name, values in to_dict(config).items()}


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
