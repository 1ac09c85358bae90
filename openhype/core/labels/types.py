"""The neutral in-memory form of evaluation labels, shared by every label format.

Convention: a mask is an `(H, W)` bool array at the label's own size (row = y, column = x); a box
is an inclusive pixel box `(x0, y0, x1, y1)` with `0 <= x0 <= x1 < W` and `0 <= y0 <= y1 < H`, so
pixel `(x, y)` lies in it when `x0 <= x <= x1` and `y0 <= y <= y1`. A prompt may carry several
boxes (LERF-OVS lists one per annotated instance): localisation is a hit when a peak lies in ANY of
them. `kind` is "object" or "part". `LabelledPrompt` has the `prompt`, `kind` and `mask` fields of
`openhype.core.data.synthetic_info.PromptAnnotation`; `boxes_of` gives the boxes of either type, so one
evaluation loop can consume both.

Instances validate themselves and raise `InputError` (they are built from user files); masks are
stored as read-only bool copies. Equality compares masks by value; `source` (the file a frame was
read from) takes no part in it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from openhype.core.errors import InputError

LABEL_FORMATS = ("lerf-ovs", "scannetpp")  # the label-file formats read here (`eval --format`)
KINDS = ("object", "part")

Box = tuple[int, int, int, int]


def _box(value: Any, width: int, height: int, where: str) -> Box:
    """An inclusive box as four Python ints, checked against a `width` x `height` image."""
    if not isinstance(value, (tuple, list, np.ndarray)) or any(isinstance(v, bool) for v in value):
        raise InputError(f"{where}: box {value!r} is not four integers")
    try:
        numbers = [int(v) for v in value]
        integral = all(float(v) == n for v, n in zip(value, numbers))
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{where}: box {value!r} is not four integers") from None
    if len(numbers) != 4 or not integral:
        raise InputError(f"{where}: box {value!r} is not four integers")
    x0, y0, x1, y1 = numbers
    if not (0 <= x0 <= x1 < width and 0 <= y0 <= y1 < height):
        raise InputError(f"{where}: box {tuple(numbers)} is not an inclusive box inside a {width}x{height} image")
    return x0, y0, x1, y1


@dataclasses.dataclass(frozen=True, eq=False)
class LabelledPrompt:
    """One text query of a labelled frame.

    prompt: the query text (the file's category); kind: "object" | "part";
    mask: (H, W) bool at the label's size; boxes: one or more inclusive (x0, y0, x1, y1) boxes.
    """

    prompt: str
    kind: str
    mask: np.ndarray
    boxes: tuple[Box, ...]

    def __post_init__(self) -> None:
        where = f"prompt {self.prompt!r}"
        if not isinstance(self.prompt, str) or not self.prompt.strip():
            raise InputError(f"{where}: the prompt must be a non-empty string")
        if self.kind not in KINDS:
            raise InputError(f"{where}: kind must be one of {KINDS}, got {self.kind!r}")
        mask = np.asarray(self.mask)
        if mask.ndim != 2 or mask.shape[0] < 1 or mask.shape[1] < 1:
            raise InputError(f"{where}: mask must be a non-empty (H, W) array, got shape {mask.shape}")
        mask = mask != 0  # a bool copy, so the caller's array can change without touching this one
        mask.setflags(write=False)
        object.__setattr__(self, "mask", mask)
        height, width = mask.shape
        boxes = tuple(_box(box, width, height, where) for box in self.boxes)
        if not boxes:
            raise InputError(f"{where}: at least one box is needed")
        object.__setattr__(self, "boxes", boxes)

    @classmethod
    def from_annotation(cls, annotation: Any) -> LabelledPrompt:
        """The `LabelledPrompt` of a `PromptAnnotation` (its one box becomes `boxes`)."""
        return cls(annotation.prompt, annotation.kind, annotation.mask, (tuple(annotation.box),))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LabelledPrompt):
            return NotImplemented
        return ((self.prompt, self.kind, self.boxes) == (other.prompt, other.kind, other.boxes)
                and np.array_equal(self.mask, other.mask))

    __hash__ = None  # masks are arrays: equal by value, so not hashable


@dataclasses.dataclass(frozen=True, eq=False)
class LabelledFrame:
    """The labels of one image.

    name: the image name's stem (enforced), matched against the scene's frame names (`match_frames`);
    image_name: the image name as the file writes it ("frame_00001.jpg");
    height, width: the label's size (every mask is (height, width));
    prompts: distinct prompt texts; camera: the file's camera entry where the format has one;
    source: the label file it was read from (None when built in memory).
    """

    name: str
    image_name: str
    height: int
    width: int
    prompts: tuple[LabelledPrompt, ...]
    camera: Mapping[str, Any] | None = None
    source: Path | None = None

    def __post_init__(self) -> None:
        where = f"frame {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"{where}: the name must be a non-empty string")
        if not isinstance(self.image_name, str) or not self.image_name:
            raise InputError(f"{where}: the image name must be a non-empty string")
        if Path(self.image_name).stem != self.name:
            raise InputError(f"{where}: the name must be the stem of the image name {self.image_name!r}")
        for key in ("height", "width"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise InputError(f"{where}: {key} must be a positive integer, got {value!r}")
            object.__setattr__(self, key, int(value))
        prompts = tuple(self.prompts)
        seen = set()
        for prompt in prompts:
            if not isinstance(prompt, LabelledPrompt):
                raise InputError(f"{where}: prompts must be LabelledPrompt, got {type(prompt).__name__}")
            if prompt.mask.shape != (self.height, self.width):
                raise InputError(f"{where}: mask of prompt {prompt.prompt!r} is {prompt.mask.shape[1]}x"
                                 f"{prompt.mask.shape[0]}, the frame is {self.width}x{self.height}")
            if prompt.prompt in seen:
                raise InputError(f"{where}: prompt {prompt.prompt!r} appears twice (both formats union a "
                                 f"repeated category into one prompt)")
            seen.add(prompt.prompt)
        object.__setattr__(self, "prompts", prompts)
        if self.camera is not None and not isinstance(self.camera, Mapping):
            raise InputError(f"{where}: camera must be a mapping, got {type(self.camera).__name__}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LabelledFrame):
            return NotImplemented
        mine = (self.name, self.image_name, self.height, self.width, self.prompts, self.camera)
        return mine == (other.name, other.image_name, other.height, other.width, other.prompts, other.camera)

    __hash__ = None

    def prompt(self, text: str) -> LabelledPrompt:
        for prompt in self.prompts:
            if prompt.prompt == text:
                return prompt
        raise KeyError(f"frame {self.name!r} has no prompt {text!r}")


def boxes_of(annotation: Any) -> tuple[Box, ...]:
    """The boxes of a `LabelledPrompt` (`boxes`) or of a `PromptAnnotation` (its one `box`)."""
    boxes = getattr(annotation, "boxes", None)
    return tuple(boxes) if boxes is not None else (tuple(annotation.box),)


def hit_any(peaks: np.ndarray, boxes: Iterable[Box]) -> bool:
    """Whether any True pixel of `peaks` (H, W) bool lies in any inclusive box."""
    return any(bool(peaks[y0:y1 + 1, x0:x1 + 1].any()) for x0, y0, x1, y1 in boxes)
