"""Min-max scaling of relevancies, the one home of the rule the protocol, the pictures and the viewer share.

Convention: works on numpy arrays and torch tensors alike and keeps their dtype; the scale is the values'
own minimum and maximum, so a flat input becomes 0 everywhere (the 1e-9 keeps it finite, as the authors'
release does).
"""

from __future__ import annotations

from typing import TypeVar

Values = TypeVar("Values")  # a numpy array or a torch tensor


def min_max(values: Values) -> Values:
    """`values` shifted by their minimum and divided by their range: [0, 1]."""
    shifted = values - values.min()
    return shifted / (shifted.max() + 1e-9)


def upper_half(values: Values) -> Values:
    """The protocol's normalisation: min-max, then 2x - 1 clipped to [0, 1] (the lower half of the range is
    0)."""
    return (min_max(values) * 2.0 - 1.0).clip(0.0, 1.0)
