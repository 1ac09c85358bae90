"""Checks shared by the label readers and writers; every failure is one `InputError` naming the file.

Convention: messages read "FILE: objects[2].bbox: what is wrong"; the key path after the file
names the JSON entry. Coordinates in files are image pixel coordinates (x right, y down, pixel
(x, y) covers index column x and row y); they may lie up to `EDGE_TOLERANCE` pixels beyond the
pixel-index range [0, W - 1] (annotation tools put vertices on the image's outer edge, x = W, or
at -0.5), and are clipped into the image. Farther out is an error. A label's size (`info`) is at most
`MAX_LABEL_SIDE` pixels a side, and where the scene frame it labels is known (a `FrameSize` lookup), the
frame's size scaled by one factor from 1/`MAX_LABEL_SCALE` to `MAX_LABEL_SCALE` (the same aspect ratio):
both are checked before any mask is made, so a wrong size costs no memory and scores nothing silently.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from openhype.core.errors import InputError
from openhype.core.labels.types import Box, LabelledFrame, LabelledPrompt

EDGE_TOLERANCE = 1.0  # pixels beyond [0, W - 1] x [0, H - 1] that a coordinate may lie
MAX_LABEL_SIDE = 20_000  # pixels: more than any camera's image; a mask of 20,000^2 is 400 MB already
MAX_LABEL_SCALE = 8  # labels at the capture's size score frames trained up to 8x smaller (and the converse)

# a label frame's name -> (height, width) of the scene frame it labels, or None where the scene has none
FrameSize = Callable[[str], "tuple[int, int] | None"]


def fail(path: Path, where: str, message: str) -> NoReturn:
    raise InputError(f"{path}: {where}: {message}" if where else f"{path}: {message}")


def label_files(folder: str | Path) -> list[Path]:
    """Every `*.json` directly in `folder`, sorted by name; hidden files (".name.json", such as
    macOS's "._frame_00001.json") are not label files."""
    folder = Path(folder)
    if not folder.exists():
        raise InputError(f"{folder}: label folder not found")
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder (expected a folder of per-frame label JSON files)")
    files = sorted(path for path in folder.glob("*.json") if path.is_file() and not path.name.startswith("."))
    if not files:
        raise InputError(f"{folder}: no label files (*.json) in the folder")
    return files


def load_object(path: Path) -> dict[str, Any]:
    """The JSON object in `path`."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        fail(path, "", "file not found")
    except UnicodeDecodeError:
        fail(path, "", "not UTF-8 text")
    except json.JSONDecodeError as error:
        fail(path, "", f"malformed JSON (line {error.lineno}, column {error.colno}: {error.msg})")
    except (OSError, RecursionError) as error:
        fail(path, "", f"cannot be read ({error})")
    if not isinstance(data, dict):
        fail(path, "", f"the top level must be a JSON object, got {_json_name(type(data))}")
    return data


def get(mapping: dict[str, Any], key: str, path: Path, where: str) -> Any:
    if key not in mapping:
        fail(path, where, f"missing key {key!r}")
    return mapping[key]


_JSON_NAMES = {dict: "a JSON object", list: "a list", str: "a string", int: "a number", float: "a number",
               bool: "true or false", type(None): "null"}


def _json_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(dict.fromkeys(_JSON_NAMES.get(k, k.__name__) for k in kinds))


def typed(value: Any, kind: type | tuple[type, ...], path: Path, where: str) -> Any:
    """`value` if it has JSON type `kind` (dict, list, str, bool, or (int, float) for numbers)."""
    # bool is an int in Python; a true/false where a number belongs is still wrong
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        fail(path, where, f"must be {_json_name(kind)}, got {_json_name(type(value))} {value!r:.40}")
    return value


def number(value: Any, path: Path, where: str) -> float:
    typed(value, (int, float), path, where)
    try:
        result = float(value)
    except OverflowError:
        result = math.inf
    if not math.isfinite(result):
        fail(path, where, f"{value!r} is not a finite number")
    return result


def size(value: Any, path: Path, where: str) -> int:
    """A positive integral width or height (979 or 979.0)."""
    result = number(value, path, where)
    if result <= 0 or result != int(result):
        fail(path, where, f"must be a positive integer, got {value!r}")
    return int(result)


def category(value: Any, path: Path, where: str) -> str:
    typed(value, str, path, where)
    if not value.strip():
        fail(path, where, "the category is empty")
    return value


def in_image(value: float, limit: int, path: Path, where: str) -> float:
    """`value` checked to lie within the tolerance of [0, limit - 1]."""
    if not -EDGE_TOLERANCE <= value <= limit - 1 + EDGE_TOLERANCE:
        fail(path, where, f"{value:g} lies outside the image (0..{limit - 1}, tolerance {EDGE_TOLERANCE:g} px)")
    return value


def bbox(value: Any, width: int, height: int, path: Path, where: str) -> Box:
    """An inclusive pixel box from a file's [x1, y1, x2, y2] (or [[x1, y1], [x2, y2]]).

    The LangSplat protocol counts pixel (x, y) as inside when x1 <= x <= x2 and y1 <= y <= y2, so
    fractional bounds become (ceil x1, ceil y1, floor x2, floor y2): the same pixels, as integers.
    """
    typed(value, list, path, where)
    if len(value) == 2 and all(isinstance(pair, list) and len(pair) == 2 for pair in value):
        value = value[0] + value[1]
    if len(value) != 4:
        fail(path, where, f"bbox must be [x1, y1, x2, y2], got {len(value)} values")
    x1, y1, x2, y2 = (number(v, path, f"{where}[{i}]") for i, v in enumerate(value))
    if x2 < x1:
        fail(path, where, f"bbox {value} has x2 < x1")
    if y2 < y1:
        fail(path, where, f"bbox {value} has y2 < y1")
    for index, (coordinate, limit) in enumerate(zip((x1, y1, x2, y2), (width, height) * 2)):
        in_image(coordinate, limit, path, f"{where}[{index}]")
    box = (max(0, math.ceil(x1)), max(0, math.ceil(y1)), min(width - 1, math.floor(x2)),
           min(height - 1, math.floor(y2)))
    if box[0] > box[2] or box[1] > box[3]:
        fail(path, where, f"bbox {value} contains no whole pixel")
    return box


def check_scale(path: Path, height: int, width: int, frame_height: int, frame_width: int) -> None:
    """The label's size is the frame's scaled by one factor in [1/MAX_LABEL_SCALE, MAX_LABEL_SCALE]; the
    height may miss the scaled one by the rounding of a downscaled image (max(1, 2 x scale) pixels)."""
    scale = width / frame_width
    if not 1 / MAX_LABEL_SCALE <= scale <= MAX_LABEL_SCALE or \
            abs(height - frame_height * scale) > max(1.0, 2 * scale):
        fail(path, "info", f"the label is {width}x{height} but its frame is {frame_width}x{frame_height}; a label "
                           f"must be its frame's size scaled by one factor from 1/{MAX_LABEL_SCALE} to "
                           f"{MAX_LABEL_SCALE} (the same aspect ratio)")


def info(data: dict[str, Any], path: Path, frame_size: FrameSize | None = None
         ) -> tuple[dict[str, Any], str, str, int, int]:
    """(info, image_name, name, height, width) of a frame's `info` entry. `name` is the optional
    `info.frame` (the scene frame's name, where the image name follows another numbering, as LangSplat's
    does), else the image name's stem; with `info.frame`, `image_name` is that name with the file's image
    suffix. The size is checked (module docstring) before it is returned."""
    entry = typed(get(data, "info", path, ""), dict, path, "info")
    image_name = typed(get(entry, "name", path, "info"), str, path, "info.name")
    if "frame" in entry:
        name = typed(entry["frame"], str, path, "info.frame")
        if not name or Path(name).name != name or Path(name).suffix:
            fail(path, "info.frame", f"{name!r} is not a frame name (a file name without suffix)")
        image_name = name + Path(image_name).suffix
    name = Path(image_name).stem
    if not name:
        fail(path, "info.name", f"image name {image_name!r} has no file name stem")
    width = size(get(entry, "width", path, "info"), path, "info.width")
    height = size(get(entry, "height", path, "info"), path, "info.height")
    for key, value in (("info.width", width), ("info.height", height)):
        if value > MAX_LABEL_SIDE:
            fail(path, key, f"{value} pixels is larger than any image read here (at most {MAX_LABEL_SIDE:,})")
    expected = frame_size(name) if frame_size is not None else None
    if expected is not None:
        check_scale(path, height, width, *expected)
    return entry, image_name, name, height, width


def objects(data: dict[str, Any], path: Path) -> list[dict[str, Any]]:
    entries = typed(get(data, "objects", path, ""), list, path, "objects")
    for index, entry in enumerate(entries):
        typed(entry, dict, path, f"objects[{index}]")
    return entries


def read_frames(folder: str | Path, read_one: Callable[[Path], LabelledFrame]) -> list[LabelledFrame]:
    """Every label file of `folder` read by `read_one`; frame names must be distinct."""
    frames = [read_one(path) for path in label_files(folder)]
    first: dict[str, LabelledFrame] = {}
    for frame in frames:
        if frame.name in first:
            raise InputError(f"{frame.source}: frame name {frame.name!r} (image {frame.image_name!r}) is "
                             f"also the frame of {first[frame.name].source}")
        first[frame.name] = frame
    return frames


class PromptUnion:
    """The prompts of one label file, repeated categories unioned: masks ORed, boxes kept in order (exact
    repeats dropped); a category may not be a part in one entry and an object in another."""

    def __init__(self, path: Path, height: int, width: int):
        self.path, self.shape = path, (height, width)
        self.prompts: dict[str, dict[str, Any]] = {}  # category -> mask, boxes, kind, first entry

    def add(self, text: str, kind: str, mask: np.ndarray, box: Box, index: int, where: str) -> None:
        prompt = self.prompts.setdefault(text, {"mask": np.zeros(self.shape, dtype=bool), "boxes": [],
                                                "kind": kind, "first": index})
        if prompt["kind"] != kind:
            fail(self.path, f"{where}.is_part", f"category {text!r} is {kind!r} here but {prompt['kind']!r} in "
                                                f"objects[{prompt['first']}]")
        prompt["mask"] |= mask
        prompt["boxes"].append(box)

    def labelled(self) -> tuple[LabelledPrompt, ...]:
        return tuple(LabelledPrompt(text, prompt["kind"], prompt["mask"], distinct(prompt["boxes"]))
                     for text, prompt in self.prompts.items())


def distinct(boxes: Iterable[Box]) -> tuple[Box, ...]:
    """`boxes` without repeats, first occurrences in order (a repeat never changes a hit)."""
    return tuple(dict.fromkeys(boxes))


def frames_to_write(frames: Iterable[LabelledFrame], folder: Path) -> list[LabelledFrame]:
    """`frames` checked for writing: LabelledFrame, distinct names usable as file names."""
    frames = list(frames)
    names: set[str] = set()
    for index, frame in enumerate(frames):
        if not isinstance(frame, LabelledFrame):
            raise InputError(f"{folder}: frame {index} is a {type(frame).__name__}, not a LabelledFrame")
        if frame.name in (".", "..") or Path(frame.name).name != frame.name or "\\" in frame.name:
            raise InputError(f"{folder}: frame name {frame.name!r} cannot be a file name")
        if frame.name in names:
            raise InputError(f"{folder}: frame name {frame.name!r} appears twice")
        names.add(frame.name)
    return frames


def int_list(values: np.ndarray) -> list:
    """Nested lists of Python ints (JSON cannot hold numpy integers)."""
    return np.asarray(values).astype(int).tolist()
