"""Bad label files: each raises one InputError whose one-line message names the file and the entry.

Every case edits a valid frame (or writes raw text) into `frame_00002.json` beside a valid
`frame_00001.json`, so the message must name the bad file, not just any file of the folder.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from openhype.core.errors import InputError
from openhype.core.labels import read_lerf_ovs, read_scannetpp

READERS = {"lerf": read_lerf_ovs, "scannetpp": read_scannetpp}
W, H = 8, 6


def _base(fmt: str, image: str = "frame_00002.jpg") -> dict[str, Any]:
    info = {"name": image, "width": W, "height": H}
    entry = {"category": "cup", "bbox": [1, 1, 3, 3]}
    if fmt == "lerf":
        entry["segmentation"] = [[1, 1], [3, 1], [3, 3], [1, 3]]
    else:
        info["camera"] = {"fx": 10.0}
        entry.update({"path_to_mask": "masks/cup.png", "is_part": False})
    return {"info": info, "objects": [entry]}


def _folder(tmp_path: Path, fmt: str) -> Path:
    folder = tmp_path / "labels"
    folder.mkdir()
    (folder / "frame_00001.json").write_text(json.dumps(_base(fmt, "frame_00001.jpg")))
    if fmt == "scannetpp":
        (folder / "masks").mkdir()
        mask = np.zeros((H, W), dtype=np.uint8)
        mask[1:4, 1:4] = 255
        Image.fromarray(mask).save(folder / "masks" / "cup.png")
    return folder


def put(keys: str, value: Any) -> Callable:
    """An edit setting the entry at dotted `keys` ("objects.0.bbox") to `value`."""
    def edit(document, folder):
        *parents, last = [int(k) if k.isdigit() else k for k in keys.split(".")]
        target = document
        for key in parents:
            target = target[key]
        target[last] = value
        return document
    return edit


def drop(keys: str) -> Callable:
    def edit(document, folder):
        *parents, last = [int(k) if k.isdigit() else k for k in keys.split(".")]
        target = document
        for key in parents:
            target = target[key]
        del target[last]
        return document
    return edit


def raw(text: str | bytes) -> Callable:
    return lambda document, folder: text


def replaced(old: str, new: str) -> Callable:
    """The valid frame's JSON text with `old` replaced (for literals json.dumps cannot write)."""
    def edit(document, folder):
        text = json.dumps(document)
        assert old in text
        return text.replace(old, new)
    return edit


def second_entry(**changes) -> Callable:
    def edit(document, folder):
        document["objects"].append({**document["objects"][0], **changes})
        return document
    return edit


def mask_file(name: str, content: bytes | np.ndarray | None) -> Callable:
    """Point objects[0] at masks/<name>, written with `content` (None: not written)."""
    def edit(document, folder):
        if isinstance(content, bytes):
            (folder / "masks" / name).write_bytes(content)
        elif content is not None:
            Image.fromarray(content).save(folder / "masks" / name)
        document["objects"][0]["path_to_mask"] = f"masks/{name}"
        return document
    return edit


BOTH = ("lerf", "scannetpp")
CASES = [
    # (case id, formats, edit, fragments the message must hold after the file name)
    ("malformed JSON", BOTH, raw('{"info": {"name": '), ["malformed JSON", "line 1"]),
    ("empty file", BOTH, raw(""), ["malformed JSON"]),
    ("not UTF-8", BOTH, raw(b"\xff\xfe{}"), ["not UTF-8"]),
    ("top level a list", BOTH, raw("[]"), ["top level must be a JSON object, got a list"]),
    ("no info", BOTH, drop("info"), ["missing key 'info'"]),
    ("info a list", BOTH, put("info", []), ["info: must be a JSON object, got a list"]),
    ("no name", BOTH, drop("info.name"), ["info: missing key 'name'"]),
    ("name a number", BOTH, put("info.name", 2), ["info.name:"]),
    ("name empty", BOTH, put("info.name", ""), ["info.name:", "no file name stem"]),
    ("no width", BOTH, drop("info.width"), ["info: missing key 'width'"]),
    ("no height", BOTH, drop("info.height"), ["info: missing key 'height'"]),
    ("width zero", BOTH, put("info.width", 0), ["info.width:", "positive integer"]),
    ("height negative", BOTH, put("info.height", -6), ["info.height:", "positive integer"]),
    ("width fractional", BOTH, put("info.width", 7.5), ["info.width:", "positive integer"]),
    ("width a string", BOTH, put("info.width", "8"), ["info.width:", "must be a number, got a string"]),
    ("width a bool", BOTH, put("info.width", True), ["info.width:", "must be a number, got true or false"]),
    ("height NaN", BOTH, put("info.height", float("nan")), ["info.height:", "not a finite number"]),
    ("width overflowing", BOTH, replaced('"width": 8', '"width": 1e400'), ["info.width:", "not a finite number"]),
    ("no objects", BOTH, drop("objects"), ["missing key 'objects'"]),
    ("objects a mapping", BOTH, put("objects", {}), ["objects: must be a list, got a JSON object"]),
    ("object a string", BOTH, put("objects.0", "cup"), ["objects[0]:", "must be a JSON object, got a string"]),
    ("no category", BOTH, drop("objects.0.category"), ["objects[0]: missing key 'category'"]),
    ("category empty", BOTH, put("objects.0.category", ""), ["objects[0].category:", "empty"]),
    ("category blank", BOTH, put("objects.0.category", "  "), ["objects[0].category:", "empty"]),
    ("category a number", BOTH, put("objects.0.category", 3),
     ["objects[0].category:", "must be a string, got a number"]),
    ("no bbox", BOTH, drop("objects.0.bbox"), ["objects[0]: missing key 'bbox'"]),
    ("bbox a string", BOTH, put("objects.0.bbox", "1,1,3,3"), ["objects[0].bbox:", "must be a list"]),
    ("bbox of 3", BOTH, put("objects.0.bbox", [1, 1, 3]), ["objects[0].bbox:", "got 3 values"]),
    ("bbox of 5", BOTH, put("objects.0.bbox", [1, 1, 3, 3, 3]), ["objects[0].bbox:", "got 5 values"]),
    ("bbox with a string", BOTH, put("objects.0.bbox", [1, "1", 3, 3]), ["objects[0].bbox[1]:", "must be a number"]),
    ("bbox with a bool", BOTH, put("objects.0.bbox", [1, 1, True, 3]), ["objects[0].bbox[2]:", "must be a number"]),
    ("bbox NaN", BOTH, put("objects.0.bbox", [1, 1, float("nan"), 3]), ["objects[0].bbox[2]:", "not a finite"]),
    ("bbox infinite", BOTH, put("objects.0.bbox", [1, float("-inf"), 3, 3]), ["objects[0].bbox[1]:", "not a finite"]),
    ("bbox x2 < x1", BOTH, put("objects.0.bbox", [3, 1, 1, 3]), ["objects[0].bbox:", "has x2 < x1"]),
    ("bbox y2 < y1", BOTH, put("objects.0.bbox", [1, 3, 3, 1]), ["objects[0].bbox:", "has y2 < y1"]),
    ("bbox past the right", BOTH, put("objects.0.bbox", [1, 1, W + 1.5, 3]),
     ["objects[0].bbox[2]:", "outside the image"]),
    ("bbox past the bottom", BOTH, put("objects.0.bbox", [1, 1, 3, H + 2]),
     ["objects[0].bbox[3]:", "outside the image"]),
    ("bbox before the left", BOTH, put("objects.0.bbox", [-1.5, 1, 3, 3]),
     ["objects[0].bbox[0]:", "outside the image"]),
    ("bbox between pixels", BOTH, put("objects.0.bbox", [2.2, 1, 2.8, 3]), ["objects[0].bbox:", "no whole pixel"]),
    ("is_part a string", BOTH, put("objects.0.is_part", "yes"), ["objects[0].is_part:", "must be true or false"]),
    ("part and object", BOTH, second_entry(is_part=True), ["objects[1].is_part:", "'part' here but 'object'"]),
    # LERF-OVS polygons
    ("no segmentation", ("lerf",), drop("objects.0.segmentation"), ["objects[0]: missing key 'segmentation'"]),
    ("segmentation a mapping", ("lerf",), put("objects.0.segmentation", {"x": 1}),
     ["objects[0].segmentation:", "must be a list"]),
    ("segmentation empty", ("lerf",), put("objects.0.segmentation", []), ["objects[0].segmentation:", "got 0"]),
    ("two points", ("lerf",), put("objects.0.segmentation", [[1, 1], [3, 3]]),
     ["objects[0].segmentation:", "at least 3 points, got 2"]),
    ("point of 3", ("lerf",), put("objects.0.segmentation", [[1, 1], [3, 1, 0], [3, 3]]),
     ["objects[0].segmentation[1]:", "[x, y]"]),
    ("COCO nesting", ("lerf",), put("objects.0.segmentation", [[[1, 1], [3, 1], [3, 3]]]),
     ["objects[0].segmentation:", "at least 3 points"]),
    ("flat COCO list", ("lerf",), put("objects.0.segmentation", [1, 1, 3, 1, 3, 3]),
     ["objects[0].segmentation[0]:", "[x, y]"]),
    ("point a string", ("lerf",), put("objects.0.segmentation", [[1, 1], ["3", 1], [3, 3]]),
     ["objects[0].segmentation[1]:", "must be a number"]),
    ("point NaN", ("lerf",), put("objects.0.segmentation", [[1, 1], [3, float("nan")], [3, 3]]),
     ["objects[0].segmentation[1]:", "not a finite"]),
    ("point past the right", ("lerf",), put("objects.0.segmentation", [[1, 1], [W + 1.01, 1], [3, 3]]),
     ["objects[0].segmentation[1]:", "outside the image"]),
    ("point above the top", ("lerf",), put("objects.0.segmentation", [[1, -2], [3, 1], [3, 3]]),
     ["objects[0].segmentation[0]:", "outside the image"]),
    # ScanNet++ cameras and mask images
    ("no camera", ("scannetpp",), drop("info.camera"), ["info: missing key 'camera'"]),
    ("camera a list", ("scannetpp",), put("info.camera", [1, 2]), ["info.camera:", "must be a JSON object"]),
    ("no path_to_mask", ("scannetpp",), drop("objects.0.path_to_mask"), ["objects[0]: missing key 'path_to_mask'"]),
    ("path_to_mask a number", ("scannetpp",), put("objects.0.path_to_mask", 3),
     ["objects[0].path_to_mask:", "must be a string"]),
    ("path_to_mask empty", ("scannetpp",), put("objects.0.path_to_mask", ""), ["objects[0].path_to_mask:", "empty"]),
    ("mask missing", ("scannetpp",), mask_file("gone.png", None), ["objects[0].path_to_mask:", "gone.png not found"]),
    ("mask a folder", ("scannetpp",), put("objects.0.path_to_mask", "masks"),
     ["objects[0].path_to_mask:", "masks is not a file"]),
    ("mask unreadable", ("scannetpp",), mask_file("bad.png", b"\x89PNG not really"),
     ["objects[0].path_to_mask:", "bad.png cannot be read"]),
    ("mask too narrow", ("scannetpp",), mask_file("small.png", np.zeros((H, W - 1), np.uint8)),
     ["objects[0].path_to_mask:", f"is {W - 1}x{H}, the frame is {W}x{H}"]),
    ("mask transposed", ("scannetpp",), mask_file("tall.png", np.zeros((W, H), np.uint8)),
     ["objects[0].path_to_mask:", f"is {H}x{W}, the frame is {W}x{H}"]),
]
PARAMETERS = [pytest.param(fmt, edit, fragments, id=f"{fmt}: {name}")
              for name, formats, edit, fragments in CASES for fmt in formats]


@pytest.mark.parametrize("fmt, edit, fragments", PARAMETERS)
def test_a_bad_label_file_raises_one_input_error_naming_it(tmp_path, fmt, edit, fragments):
    folder = _folder(tmp_path, fmt)
    bad = folder / "frame_00002.json"
    content = edit(copy.deepcopy(_base(fmt)), folder)
    if isinstance(content, bytes):
        bad.write_bytes(content)
    else:
        bad.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(InputError) as error:
        READERS[fmt](folder)
    message = str(error.value)
    assert message.startswith(f"{bad}: "), message
    assert "\n" not in message and "Traceback" not in message
    for fragment in fragments:
        assert fragment in message, message


@pytest.mark.parametrize("fmt", BOTH)
def test_a_valid_frame_beside_them_reads(tmp_path, fmt):
    """The base frame of the table is valid: each case fails for its own edit only."""
    folder = _folder(tmp_path, fmt)
    (folder / "frame_00002.json").write_text(json.dumps(_base(fmt)))
    frames = READERS[fmt](folder)
    assert [f.name for f in frames] == ["frame_00001", "frame_00002"]
    assert frames[1].prompts[0].boxes == ((1, 1, 3, 3),) and frames[1].prompts[0].mask.sum() == 9


def _absent(root: Path) -> Path:
    return root / "absent"


def _a_file(root: Path) -> Path:
    (root / "file.json").write_text("{}")
    return root / "file.json"


def _empty(root: Path) -> Path:
    (root / "empty").mkdir()
    return root / "empty"


def _images_only(root: Path) -> Path:
    """Images, a folder named like a label file and a hidden file, but no label file."""
    (root / "images" / "sub.json").mkdir(parents=True)
    (root / "images" / "frame_00001.jpg").write_bytes(b"")
    (root / "images" / "._frame_00001.json").write_bytes(b"\x00\x05\x16\x07")
    return root / "images"


@pytest.mark.parametrize("fmt", BOTH)
@pytest.mark.parametrize("setup, fragment", [(_absent, "label folder not found"), (_a_file, "not a folder"),
                                             (_empty, "no label files"), (_images_only, "no label files")])
def test_a_bad_folder_raises_one_input_error_naming_it(tmp_path, fmt, setup, fragment):
    folder = setup(tmp_path)
    with pytest.raises(InputError) as error:
        READERS[fmt](folder)
    assert str(error.value).startswith(f"{folder}: {fragment}"), str(error.value)


@pytest.mark.parametrize("fmt", BOTH)
def test_duplicate_frame_names_name_both_files(tmp_path, fmt):
    folder = _folder(tmp_path, fmt)
    copy_path = folder / "frame_00001_copy.json"
    copy_path.write_text(json.dumps(_base(fmt, "other/frame_00001.png")))  # same stem, another file
    with pytest.raises(InputError) as error:
        READERS[fmt](folder)
    message = str(error.value)
    assert message.startswith(f"{copy_path}: ") and str(folder / "frame_00001.json") in message
    assert "'frame_00001'" in message
