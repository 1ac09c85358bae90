"""Aligning labels with a scene: which scene frame a label belongs to, and at which size to score.

Convention: the protocol runs at the LABEL's own size (height, width), never the render's: masks
and boxes stay as annotated, and a relevancy map rendered at another size is resized to the label
first (`resize_relevancy`, bilinear). The protocol's filters then scale with the label's width
(`Protocol.for_width(frame.width, ...)`). Relevancy maps are (H, W) float arrays.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import cv2
import numpy as np

from openhype.core.errors import InputError
from openhype.core.labels.types import LabelledFrame


def _scene_name(label_name: str, exact: set[str], by_stem: dict[str, list[str]]) -> list[str]:
    """The scene frames a label frame name matches: itself, else the frames of that stem."""
    return [label_name] if label_name in exact else by_stem.get(label_name, [])


def _names(frame_names: Iterable[str]) -> tuple[list[str], set[str], dict[str, list[str]]]:
    names = list(frame_names)
    by_stem: dict[str, list[str]] = {}
    for name in names:
        by_stem.setdefault(Path(name).stem, []).append(name)
    return names, set(names), by_stem


def frame_size_lookup(frame_sizes: dict[str, tuple[int, int]]) -> Callable[[str], tuple[int, int] | None]:
    """A label frame name -> (height, width) of the one scene frame it matches (`match_frames`' rule), or
    None (no such frame, or several: `match_frames` says so). `frame_sizes`: {scene frame name: (h, w)}."""
    _, exact, by_stem = _names(frame_sizes)

    def size(label_name: str) -> tuple[int, int] | None:
        candidates = _scene_name(label_name, exact, by_stem)
        return frame_sizes[candidates[0]] if len(candidates) == 1 else None

    return size


def match_frames(labelled_frames: Iterable[LabelledFrame], frame_names: Iterable[str]) -> dict[str, LabelledFrame]:
    """{scene frame name: its labelled frame}, in label order.

    A label frame matches the scene frame whose name equals its `name` (the image-name stem, as
    the scene loaders name frames) or, failing that, the one scene frame whose name has that stem
    ("frame_00001.jpg"). A label whose frame the scene lacks, or whose stem several scene frames
    share, raises an `InputError` naming the label file.
    """
    names, exact, by_stem = _names(frame_names)
    matched: dict[str, LabelledFrame] = {}
    for frame in labelled_frames:
        where = frame.source if frame.source is not None else f"frame {frame.name!r}"
        candidates = _scene_name(frame.name, exact, by_stem)
        if not candidates:
            raise InputError(f"{where}: the scene has no frame {frame.name!r} (image {frame.image_name!r}; "
                             f"the scene has {len(names)} frames)")
        if len(candidates) > 1:
            raise InputError(f"{where}: frame {frame.name!r} matches several scene frames {candidates}")
        scene_name = candidates[0]
        if scene_name in matched:
            raise InputError(f"{where}: scene frame {scene_name!r} is also labelled by "
                             f"{matched[scene_name].source or matched[scene_name].name}")
        matched[scene_name] = frame
    return matched


def protocol_size(frame: LabelledFrame) -> tuple[int, int]:
    """(height, width) at which the protocol scores `frame`: the label's own size."""
    return frame.height, frame.width


def resize_relevancy(relevancy: np.ndarray, height: int, width: int) -> np.ndarray:
    """A relevancy map (H, W) float resized to (height, width) bilinearly (cv2 INTER_LINEAR, pixel
    centres aligned, edges replicated); float32 stays float32, anything else becomes float64.
    The same size returns an unchanged copy."""
    values = np.asarray(relevancy)
    if values.ndim != 2 or values.shape[0] < 1 or values.shape[1] < 1:
        raise InputError(f"relevancy must be a non-empty (H, W) array, got shape {values.shape}")
    for key, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
            raise InputError(f"{key} must be a positive integer, got {value!r}")
    values = values.astype(np.float32 if values.dtype == np.float32 else np.float64)
    if values.shape == (height, width):
        return values.copy()
    return cv2.resize(values, (int(width), int(height)), interpolation=cv2.INTER_LINEAR)
