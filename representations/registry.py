"""The registry of field kinds: what the rest of the project knows about a representation.

Convention: a `FieldKind` names (as "module:attribute" strings, imported on first use, or as the objects
themselves) the kind's builder, its config dataclass and its exporter, plus the settings of a smoke run.
This module imports no representation and no torch, so listing the kinds is instant (CLI help). A new
representation is one folder under `representations/` and one entry here (or a `register_field` call
from a plug-in or a test).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from representations.base import Camera, ExportedPoints, ExportOptions, SceneField, SceneInit

Reference = str | Callable[..., Any] | type  # "module:name" (imported on first use) or the object itself


@dataclasses.dataclass(frozen=True)
class FieldKind:
    """One registered field kind.

    builder: `(config, SceneInit) -> SceneField`; config: its config dataclass (every field has a
    default); exporter: `(field, train cameras, ExportOptions) -> ExportedPoints`, or None when the kind
    exports nothing; smoke_settings: config values that make a few-step run on a tiny scene meaningful
    (what the tests train with); gaussians: its fields are `GaussianField`s (per-Gaussian features, lifting,
    the anchor loss, the 3D metric on Gaussians), which the contract test checks against the built field.
    """

    builder: Reference
    config: Reference
    exporter: Reference | None = None
    smoke_settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    gaussians: bool = False


def _resolve(reference: Reference) -> Any:
    if isinstance(reference, str):
        module_name, name = reference.split(":")
        return getattr(importlib.import_module(module_name), name)
    return reference


FIELD_REGISTRY: dict[str, FieldKind] = {
    "splat": FieldKind("representations.splat.field:build_splat_field", "representations.splat.config:SplatConfig",
                       "representations.splat.export:export_gaussians", gaussians=True),
    "nerf": FieldKind("representations.nerf.field:build_nerf_field", "representations.nerf.config:NerfConfig",
                      "representations.nerf.export:export_surface_points",
                      smoke_settings={"rays_per_batch": 256, "compile": False, "density_bias": 3.0}),
}


def register_field(kind: str, entry: FieldKind) -> None:
    """Add (or replace) a field kind at run time (plug-ins, tests)."""
    if not kind or not kind.replace("_", "").replace("-", "").isalnum():
        raise ValueError(f"field kind {kind!r}: use letters, digits, '-' and '_'")
    FIELD_REGISTRY[kind] = entry


def registered_fields() -> list[str]:
    """Names of every registered field kind."""
    return sorted(FIELD_REGISTRY)


def field_kind(kind: str) -> FieldKind:
    """The registry entry of `kind`; KeyError naming the registered kinds."""
    if kind not in FIELD_REGISTRY:
        raise KeyError(f"unknown field kind {kind!r}; registered: {', '.join(registered_fields())}")
    return FIELD_REGISTRY[kind]


def kind_has_gaussians(kind: str) -> bool:
    """Whether fields of `kind` have per-Gaussian features (the `FieldKind.gaussians` flag)."""
    return field_kind(kind).gaussians


def field_config_class(kind: str) -> type:
    """The config dataclass of `kind`."""
    return _resolve(field_kind(kind).config)


def build_field(kind: str, config: Any, init: SceneInit) -> SceneField:
    """Build the field registered as `kind` from its config dataclass and a `SceneInit`."""
    builder: Callable[[Any, SceneInit], SceneField] = _resolve(field_kind(kind).builder)
    return builder(config, init)


def export_field(kind: str, field: SceneField, cameras: list[Camera], options: ExportOptions) -> ExportedPoints:
    """The points `field` (of `kind`) exports; ValueError when the kind has no exporter."""
    entry = field_kind(kind)
    if entry.exporter is None:
        raise ValueError(f"field kind {kind!r} has no exporter")
    return _resolve(entry.exporter)(field, cameras, options)
