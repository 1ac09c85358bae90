"""ScanNet++ labels in the OpenHype release's benchmark layout: one JSON per frame plus mask PNGs.

Layout: a folder of per-frame JSON files (every `*.json` directly in it, hidden files aside), each
    {"info": {"name": "DSC01234.JPG", "width": W, "height": H, "camera": {...}, ...},
     "objects": [{"category": "...", "bbox": [x1, y1, x2, y2], "path_to_mask": "masks/...png",
                  "is_part": false}, ...]}
`path_to_mask` is relative to the JSON file; the PNG's nonzero pixels are inside (for a colour
image, nonzero in any colour channel; alpha is ignored). `camera` may be any JSON object and is
kept as the frame's `camera`; other `info` keys are ignored.

Convention: masks are (H, W) bool at the label's size and every mask image must be W x H; boxes
are inclusive pixel boxes, read as in LERF-OVS (fractional bounds become the same pixels as
integers, up to 1 px beyond the image is clipped, see `openhype.core.labels._parse`). `is_part` true
gives kind "part", false or absent "object". Entries that repeat a category are one prompt: masks
ORed, boxes kept in order (exact repeats dropped); one category may not be both part and object.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from openhype.core import atomic
from openhype.core.errors import InputError
from openhype.core.labels import _parse as parse
from openhype.core.labels.types import LabelledFrame

MASKS_FOLDER = "masks"  # the writer's mask PNGs: masks/<frame name>/<prompt index>.png


def _mask_image(json_path: Path, value: Any, height: int, width: int, where: str) -> np.ndarray:
    """(H, W) bool mask of the PNG that `path_to_mask` names, relative to the JSON file."""
    relative = parse.typed(value, str, json_path, where)
    if not relative.strip():
        parse.fail(json_path, where, "path_to_mask is empty")
    path = json_path.parent / relative
    if not path.exists():
        parse.fail(json_path, where, f"mask image {path} not found")
    if not path.is_file():
        parse.fail(json_path, where, f"mask image {path} is not a file")
    try:
        with Image.open(path) as image:
            mode = image.mode
            pixels = np.asarray(image)
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as error:
        parse.fail(json_path, where, f"mask image {path} cannot be read ({error})")
    if pixels.ndim == 3:
        colours = pixels[..., :-1] if mode in ("LA", "PA", "RGBA") else pixels
        pixels = colours.any(axis=2)
    if pixels.shape != (height, width):
        parse.fail(json_path, where, f"mask image {path} is {pixels.shape[1]}x{pixels.shape[0]}, "
                                     f"the frame is {width}x{height}")
    return pixels != 0


def _read_frame(path: Path, frame_size: parse.FrameSize | None) -> LabelledFrame:
    data = parse.load_object(path)
    entry, image_name, name, height, width = parse.info(data, path, frame_size)
    camera = parse.typed(parse.get(entry, "camera", path, "info"), dict, path, "info.camera")
    prompts = parse.PromptUnion(path, height, width)
    for index, item in enumerate(parse.objects(data, path)):
        where = f"objects[{index}]"
        text = parse.category(parse.get(item, "category", path, where), path, f"{where}.category")
        box = parse.bbox(parse.get(item, "bbox", path, where), width, height, path, f"{where}.bbox")
        mask = _mask_image(path, parse.get(item, "path_to_mask", path, where), height, width,
                           f"{where}.path_to_mask")
        is_part = parse.typed(item.get("is_part", False), bool, path, f"{where}.is_part")
        kind = "part" if is_part else "object"
        prompts.add(text, kind, mask, box, index, where)
    return LabelledFrame(name, image_name, height, width, prompts.labelled(), camera, path)


def read_scannetpp(folder: str | Path, frame_size: parse.FrameSize | None = None) -> list[LabelledFrame]:
    """The labelled frames of a ScanNet++ label folder, in file-name order.

    `frame_size` (`align.frame_size_lookup`) checks each label's size against its scene frame's before
    any mask is read. Each bad file raises one `InputError` naming it and the entry (a missing,
    unreadable or wrongly sized mask image included).
    """
    return parse.read_frames(folder, lambda path: _read_frame(path, frame_size))


def _png(mask: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(mask.astype(np.uint8) * 255).save(buffer, format="PNG")
    return buffer.getvalue()


def _document(frame: LabelledFrame, folder: Path) -> tuple[dict[str, Any], dict[str, bytes]]:
    """(the frame's JSON, {mask path relative to the folder: PNG bytes})."""
    camera = dict(frame.camera) if frame.camera is not None else {}
    try:
        json.dumps(camera, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise InputError(f"{folder}: frame {frame.name!r}: camera cannot be written as JSON ({error})") from None
    entries, images = [], {}
    for index, prompt in enumerate(frame.prompts):
        relative = f"{MASKS_FOLDER}/{frame.name}/{index:03d}.png"
        images[relative] = _png(prompt.mask)
        # one entry per box, all naming the same mask: the reader ORs equal masks and keeps the boxes
        entries.extend({"category": prompt.prompt, "bbox": list(box), "path_to_mask": relative,
                        "is_part": prompt.kind == "part"} for box in prompt.boxes)
    info = {"name": frame.image_name, "width": frame.width, "height": frame.height, "camera": camera}
    return {"info": info, "objects": entries}, images


def write_scannetpp(folder: str | Path, frames: Iterable[LabelledFrame]) -> list[Path]:
    """Write `folder/<name>.json` and `folder/masks/<name>/<k>.png` per frame; returns the JSON paths.

    Masks are 8-bit PNGs (255 inside), so reading back gives exactly the same frames; a frame
    without `camera` is written with `"camera": {}`. Every frame is converted before any file is
    written. Other files in `folder` are left alone (a stray `*.json` there would be read back too).
    """
    folder = Path(folder)
    documents = [(frame.name, *_document(frame, folder)) for frame in parse.frames_to_write(frames, folder)]
    paths = []
    for name, document, images in documents:
        for relative, data in images.items():
            atomic.write_bytes(folder / relative, data)
        paths.append(folder / f"{name}.json")
        atomic.write_text(paths[-1], json.dumps(document, indent=1) + "\n")
    return paths
