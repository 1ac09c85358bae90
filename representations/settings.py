"""Config fields with a declared domain: `setting(default, minimum=..., ...)` in a config dataclass.

Convention: the domain is plain data in the dataclass field's metadata, read by the config loader
(`openhype.core.config`), which checks every value when a config is loaded, before any work:
- `minimum` / `maximum`: value >= minimum / value <= maximum; `above` / `below`: strict bounds;
- `nonempty`: a string or list must have at least one item;
- for a list of numbers the bounds hold for every item.
Floats must always be finite; choices are `typing.Literal` annotations, not a domain: `choices(cls, name)`
reads them back, so a CLI flag or a builder checking a value names the same choices as the config.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any


def setting(default: Any, *, minimum: float | None = None, maximum: float | None = None,
            above: float | None = None, below: float | None = None, nonempty: bool = False) -> Any:
    """A dataclass field with `default` (immutable: numbers, strings, tuples) and its domain."""
    domain = {"minimum": minimum, "maximum": maximum, "above": above, "below": below, "nonempty": nonempty}
    declared = {key: value for key, value in domain.items() if value is not None and value is not False}
    return dataclasses.field(default=default, metadata={"domain": declared})


def describe(domain: dict[str, Any]) -> str:
    """The domain in words, e.g. '> 0', '>= 1 and <= 3', 'non-empty'."""
    parts = []
    for key, symbol in (("above", ">"), ("minimum", ">="), ("below", "<"), ("maximum", "<=")):
        if domain.get(key) is not None:
            parts.append(f"{symbol} {domain[key]:g}")
    if domain.get("nonempty"):
        parts.append("non-empty")
    return " and ".join(parts)


def violates(value: Any, domain: dict[str, Any]) -> bool:
    """Whether a (coerced) value lies outside `domain`."""
    if domain.get("nonempty") and isinstance(value, (str, tuple, list)) and len(value) == 0:
        return True
    items = value if isinstance(value, (tuple, list)) else (value,)
    for item in items:
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            continue
        if domain.get("minimum") is not None and item < domain["minimum"]:
            return True
        if domain.get("maximum") is not None and item > domain["maximum"]:
            return True
        if domain.get("above") is not None and item <= domain["above"]:
            return True
        if domain.get("below") is not None and item >= domain["below"]:
            return True
    return False


def choices(config_class: type, name: str) -> tuple[Any, ...]:
    """The values the `typing.Literal` annotation of field `name` of a config dataclass allows, in order."""
    annotation = typing.get_type_hints(config_class)[name]
    values = typing.get_args(annotation)
    if typing.get_origin(annotation) is not typing.Literal or not values:
        raise TypeError(f"{config_class.__name__}.{name} is not a Literal choice")
    return values
