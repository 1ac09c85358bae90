"""Sweep grids: which config keys a sweep varies, over which values, and the paper's ablation presets.

Convention: an `Axis` is one dotted config key and its values (`--set-grid KEY=V1,V2,...`, each value a
YAML scalar or flow list as `--set` reads it); the grid is the product of its axes in the order given,
the last axis varying fastest. A preset (`PRESETS`) is a named list of axes; `--set-grid` adds axes to
it, and a key is swept once. A grid point (`Setting`) is the base config (defaults < --config < --set)
with the point's values (a base that sets a seeded key, `compare.SEEDED_KEYS`, is refused as compare refuses it:
the seeds draw them); where a point sets `autoencoder.latent_dim`, every registered field's
`feature_dim` follows it (a field renders latents of that width) unless the point sets that itself or
trains on clip targets (the encoder's width). Every point's config is checked when the grid is made,
before any work; only the config module is needed, so a bad grid answers at once. A plan's size
(`planned_units`: grid points x scenes x seeds x fields) is counted from the axes alone, before any point's
config is built, and a plan above `MAX_UNITS` is refused unless the caller raises the bound.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import re
from collections.abc import Callable
from typing import Any

from openhype.core.config import Config
from openhype.core.config_loader import config_from_dict, parse_yaml
from openhype.core.errors import InputError
from openhype.studies.compare import SEEDED_BY, SEEDED_KEYS, refuse_seeded
from representations.registry import field_config_class, registered_fields

# the sections a sweep may vary: what it preprocesses, auto-encodes, trains and queries
SWEPT_SECTIONS = ("preprocess", "autoencoder", "field", "train", "query")
NOT_SWEPT = {"field.kind": "choose the fields with --fields",
             **{key: SEEDED_BY for key in SEEDED_KEYS}}
LATENT_DIM = "autoencoder.latent_dim"
MAX_UNITS = 1000  # a plan above this (days of work on a laptop) is refused unless --max-units raises it


@dataclasses.dataclass(frozen=True)
class Axis:
    """One swept key and its values (in the order they are swept)."""

    key: str
    values: tuple[Any, ...]

    @property
    def section(self) -> str:
        return self.key.split(".")[0]


# the paper's ablation tables; the noisy-view study crosses the share of noisy train views with the noise
PRESETS: dict[str, tuple[Axis, ...]] = {
    "latent-dim": (Axis(LATENT_DIM, (3, 16, 32, 64)),),
    "steps": (Axis("query.steps", (10, 20, 30)),),
    "ae-loss": (Axis("autoencoder.loss", ("distance", "angle", "distance_angle")),),
    "aggregation": (Axis("query.aggregation", ("softmax", "max", "mean", "sum")),),
    "negatives": (Axis("query.negatives", ("stepwise", "aggregated", "none")),),
    "noisy-views": (Axis("preprocess.noisy_view_fraction", (0.0, 0.33)),
                    Axis("preprocess.noisy_view_sigma", (0.2, 0.4))),
}


def text(value: Any) -> str:
    """A swept value as written on the command line (YAML-like: true, null, 0.33, [512, 256])."""
    return value if isinstance(value, str) else json.dumps(value)


def parse_axis(option: str) -> Axis:
    """One `--set-grid KEY=V1,V2,...`; an empty or repeated value list is bad input."""
    if "=" not in option:
        raise InputError(f"--set-grid {option!r}: expected KEY=V1,V2,...")
    key, raw = (part.strip() for part in option.split("=", 1))
    if not key or not all(key.split(".")):
        raise InputError(f"--set-grid {option!r}: empty key")
    values = parse_yaml(f"[{raw}]", f"--set-grid {option!r}")
    if not values:
        raise InputError(f"--set-grid {key}: empty list of values (expected {key}=V1,V2,...)")
    if any(value is None for value in values):
        raise InputError(f"--set-grid {option!r}: an empty value")
    repeated = [text(v) for i, v in enumerate(values) if v in values[:i]]
    if repeated:
        raise InputError(f"--set-grid {key}: {repeated[0]} is given twice")
    return Axis(key, tuple(values))


def grid_axes(preset: str | None, options: list[str]) -> list[Axis]:
    """The axes of `--preset` (if any) followed by those of each `--set-grid`, checked for keys a sweep
    may vary and for keys swept twice."""
    if preset is not None and preset not in PRESETS:
        raise InputError(f"--preset: unknown {preset!r} (choose from {', '.join(PRESETS)})")
    axes = list(PRESETS[preset]) if preset else []
    axes += [parse_axis(option) for option in options]
    if not axes:
        raise InputError("nothing to sweep: give --preset NAME or --set-grid KEY=V1,V2,...")
    seen: set[str] = set()
    for axis in axes:
        if axis.key in seen:
            by = f" (by --preset {preset} and --set-grid)" if preset and axis.key in {a.key for a in PRESETS[preset]} \
                else ""
            raise InputError(f"--set-grid {axis.key}: swept twice{by}")
        seen.add(axis.key)
        if axis.key in NOT_SWEPT:
            raise InputError(f"--set-grid {axis.key}: not swept here ({NOT_SWEPT[axis.key]})")
        if axis.section not in SWEPT_SECTIONS:
            raise InputError(f"--set-grid {axis.key}: a sweep varies keys of {', '.join(SWEPT_SECTIONS)} "
                             f"(the scene is made already)")
    return axes


def planned_units(axes: list[Axis], scenes: int, seeds: int, fields: int) -> int:
    """How many units a sweep of these axes plans: one per grid point, scene, seed and field kind."""
    return math.prod(len(axis.values) for axis in axes) * scenes * seeds * fields


def check_plan_size(axes: list[Axis], scenes: int, seeds: int, fields: int, max_units: int = MAX_UNITS) -> int:
    """The planned number of units (`planned_units`); more than `max_units` is bad input."""
    if max_units < 1:
        raise InputError(f"--max-units: must be at least 1, got {max_units}")
    units = planned_units(axes, scenes, seeds, fields)
    if units > max_units:
        points = math.prod(len(axis.values) for axis in axes)
        raise InputError(f"the sweep plans {units:,} units ({points:,} grid points x {scenes} scene(s) x "
                         f"{seeds} seed(s) x {fields} field(s)), more than --max-units {max_units:,}: "
                         f"narrow the grid, or raise --max-units to go on")
    return units


def slug(values: tuple[tuple[str, Any], ...]) -> str:
    """A file-name form of swept values: KEY=VALUE joined by '+', other characters as '_'; a long one is
    cut and ends in a digest of the whole."""
    name = re.sub(r"[^A-Za-z0-9._=+-]", "_", "+".join(f"{key}={text(value)}" for key, value in values))
    if len(name) > 120:
        name = f"{name[:100]}-{hashlib.sha256(name.encode()).hexdigest()[:12]}"
    return name


@dataclasses.dataclass(frozen=True)
class Setting:
    """One grid point: its swept values (key, value) in axis order, and its checked config."""

    values: tuple[tuple[str, Any], ...]
    config: Config

    @property
    def name(self) -> str:
        return ", ".join(f"{key}={text(value)}" for key, value in self.values)

    def slug(self, sections: tuple[str, ...] = SWEPT_SECTIONS) -> str:
        """`slug` of the values of keys in `sections`."""
        return slug(tuple((key, value) for key, value in self.values if key.split(".")[0] in sections))


def _assign(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise InputError(f"--set-grid {key}: {part} is not a section")
    node[parts[-1]] = value


def _has_feature_dim(kind: str) -> bool:
    return "feature_dim" in {field.name for field in dataclasses.fields(field_config_class(kind))}


def point_config(base: dict, values: tuple[tuple[str, Any], ...]) -> Config:
    """The checked config of the point `values` over the `base` mapping (see the module docstring)."""
    data = copy.deepcopy(base)
    for key, value in values:
        _assign(data, key, value)
    swept = dict(values)
    if LATENT_DIM in swept and data.get("train", {}).get("target") != "clip":
        for kind in registered_fields():
            if f"field.{kind}.feature_dim" not in swept and _has_feature_dim(kind):
                _assign(data, f"field.{kind}.feature_dim", swept[LATENT_DIM])
    where = ", ".join(f"{key}={text(value)}" for key, value in values)
    try:
        return config_from_dict(data)
    except InputError as error:
        raise InputError(f"--set-grid {where}: {error}") from None


def grid_settings(base: dict, axes: list[Axis]) -> list[Setting]:
    """Every point of the grid, in order, each config checked: first each value on its own (so an error
    names one key and value), then every combination."""
    for axis in axes:
        for value in axis.values:
            point_config(base, ((axis.key, value),))
    keys = [axis.key for axis in axes]
    return [Setting(tuple(zip(keys, combination)), point_config(base, tuple(zip(keys, combination))))
            for combination in itertools.product(*(axis.values for axis in axes))]


def sweep_grid(base: dict, preset: str | None, options: list[str], scenes: int, seeds: int, fields: int,
               max_units: int = MAX_UNITS, announce: Callable[[int], None] | None = None
               ) -> tuple[list[Axis], list[Setting]]:
    """The axes of a sweep and its grid points, each config checked: the one place they are built. A plan of
    more than `max_units` units is refused from the axes alone, before any grid point is built; `announce`
    is then told the planned number of units."""
    refuse_seeded(config_from_dict(base))
    axes = grid_axes(preset, options)
    units = check_plan_size(axes, scenes, seeds, fields, max_units)
    if announce is not None:
        announce(units)
    return axes, grid_settings(base, axes)
