"""LERF-OVS labels in LangSplat's layout: one labelme-style JSON per labelled frame.

Layout: a folder with `frame_00001.json` next to the frame's image `frame_00001.jpg`; each JSON is
    {"info": {"name": "frame_00001.jpg", "width": W, "height": H},
     "objects": [{"category": "...", "bbox": [x1, y1, x2, y2],
                  "segmentation": [[x, y], [x, y], ...]}, ...]}
Every `*.json` directly in the folder is read, hidden files aside (LangSplat globs `frame_*.json`);
images are not needed. LangSplat's evaluation parses the frame's number from `info.name` (the digits
before ".jpg") and takes number - 1 as the frame's place among the scene's images; files written for it
(`write_lerf_ovs(numbers=...)`) carry the scene frame's own name in `info.frame`, an extra key LangSplat
ignores and the reader prefers to the image name.

Convention: coordinates are pixel coordinates (x = column, y = row); masks are (H, W) bool at
the label's size; boxes are inclusive (see `openhype.core.labels.types`). A polygon is rasterised as
LangSplat's `polygon_to_mask` does: vertices cast to int32 (truncated toward zero), then
`cv2.fillPoly(mask, [points], 1)` on an (H, W) uint8 zero image, which fills the interior and the
8-connected edge pixels. Entries that repeat a category are one prompt: masks ORed, boxes kept
in order (exact repeats dropped). Boxes with fractional bounds become the inclusive integer box of
the same pixels. Vertices and box bounds may lie up to 1 px beyond the pixel range (then clipped);
a polygon needs 3 or more vertices. The format has no kinds: every prompt is `kind` (default
"object"), except that an entry carrying the optional key `"is_part": true` (which LangSplat
ignores, and which the writer adds for part prompts) is a part.

Writing is exact: `write_lerf_ovs` emits polygons whose rasterisation, ORed, is exactly each mask
(checked before writing). A polygon cannot carry a hole, and an entry cannot subtract, so a
component with holes is cut at a column through a hole into pieces until every piece's outer
contour fills exactly that piece (a ring becomes two C shapes); a mask with several components, or
cut pieces, becomes several entries with the same category, which the reader unions back. With
`polygons="outline"` the writer emits only each component's outer contour, as a hand annotation
would: holes are then filled on reading. An empty mask cannot be written (no polygon is empty).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from openhype.core import atomic
from openhype.core.errors import InputError
from openhype.core.labels import _parse as parse
from openhype.core.labels.types import KINDS, LabelledFrame

POLYGON_MODES = ("exact", "outline")


def rasterise(points: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W) bool mask of one polygon `points` (N, 2) (x, y), as LangSplat rasterises it."""
    mask = np.zeros((height, width), dtype=np.uint8)
    cv2.fillPoly(mask, [np.trunc(np.asarray(points, dtype=np.float64)).astype(np.int32)], 1)
    return mask.astype(bool)


def _outer_contour(component: np.ndarray) -> np.ndarray:
    """(N, 2) int32 outer contour of one 8-connected component, padded to at least 3 vertices."""
    contours, _ = cv2.findContours(component.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    points = contours[0][:, 0, :].astype(np.int32)
    # a single pixel or a straight run compresses to 1 or 2 vertices; repeating the last keeps the
    # same raster and meets the 3-vertex rule of the format
    return np.concatenate([points, np.repeat(points[-1:], max(0, 3 - len(points)), axis=0)])


def _components(mask: np.ndarray) -> Iterable[tuple[np.ndarray, int, int]]:
    """(component cropped to its box, x offset, y offset) of each 8-connected component."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    for label in range(1, count):
        x, y, w, h = (int(v) for v in stats[label, :4])
        yield labels[y:y + h, x:x + w] == label, x, y


def _row_runs(component: np.ndarray) -> list[np.ndarray]:
    """One degenerate polygon per horizontal run of pixels: exact for any mask, but many entries;
    only a fallback, should an outer contour ever miss pixels of its own component."""
    runs = []
    for y, row in enumerate(component):
        edges = np.flatnonzero(np.diff(np.concatenate([[0], row.astype(np.int8), [0]])))
        for x0, x1 in zip(edges[::2], edges[1::2] - 1):
            runs.append(np.array([[x0, y], [x1, y], [x1, y]], dtype=np.int32))
    return runs


def _exact_polygons(component: np.ndarray) -> list[np.ndarray]:
    """Polygons (crop coordinates) whose rasters OR to exactly `component` (h, w) bool."""
    polygons = []
    pending = [(component, 0, 0)]
    while pending:
        piece, x_offset, y_offset = pending.pop()
        for part, x, y in _components(piece):
            x, y = x + x_offset, y + y_offset
            contour = _outer_contour(part)
            filled = rasterise(contour, *part.shape)
            if np.array_equal(filled, part):
                polygons.append(contour + [x, y])
                continue
            holes = filled & ~part
            if not holes.any():
                polygons.extend(run + [x, y] for run in _row_runs(part))
                continue
            # a hole pixel's column lies strictly inside the part, so both sides are non-empty and
            # narrower: the cutting ends; the cut opens every hole it crosses
            column = int(np.argmax(holes.any(axis=0)))
            pending.append((part[:, :column], x, y))
            pending.append((part[:, column:], x + column, y))
    return polygons


def mask_to_polygons(mask: np.ndarray, mode: str = "exact") -> list[np.ndarray]:
    """Polygons for a mask (H, W) bool: a list of (N, 2) int32 (x, y) arrays, N >= 3.

    "exact": `rasterise` of each, ORed, equals `mask` exactly (holes by cutting, see the module
    docstring). "outline": one outer contour per 8-connected component (holes come back filled).
    """
    if mode not in POLYGON_MODES:
        raise InputError(f"polygons must be one of {POLYGON_MODES}, got {mode!r}")
    mask = np.asarray(mask) != 0
    polygons = []
    for component, x, y in _components(mask):
        pieces = _exact_polygons(component) if mode == "exact" else [_outer_contour(component)]
        polygons.extend(piece + [x, y] for piece in pieces)
    if mode == "exact":
        union = np.zeros(mask.shape, dtype=bool)
        for polygon in polygons:
            union |= rasterise(polygon, *mask.shape)
        if not np.array_equal(union, mask):  # a bug here, never bad input
            raise RuntimeError("mask_to_polygons: the polygons do not reproduce the mask")
    return polygons


def _polygon(value: Any, width: int, height: int, path: Path, where: str) -> np.ndarray:
    """(N, 2) float64 vertices of a `segmentation` entry, checked."""
    parse.typed(value, list, path, where)
    if len(value) < 3:
        parse.fail(path, where, f"a polygon needs at least 3 points, got {len(value)}")
    points = np.empty((len(value), 2), dtype=np.float64)
    for index, point in enumerate(value):
        here = f"{where}[{index}]"
        if not isinstance(point, list) or len(point) != 2:
            parse.fail(path, here, f"a point must be [x, y], got {point!r:.40}")
        for axis, (coordinate, limit) in enumerate(zip(point, (width, height))):
            points[index, axis] = parse.in_image(parse.number(coordinate, path, here), limit, path, here)
    return points


def _read_frame(path: Path, kind: str, frame_size: parse.FrameSize | None) -> LabelledFrame:
    data = parse.load_object(path)
    _, image_name, name, height, width = parse.info(data, path, frame_size)
    prompts = parse.PromptUnion(path, height, width)
    for index, entry in enumerate(parse.objects(data, path)):
        where = f"objects[{index}]"
        text = parse.category(parse.get(entry, "category", path, where), path, f"{where}.category")
        box = parse.bbox(parse.get(entry, "bbox", path, where), width, height, path, f"{where}.bbox")
        points = _polygon(parse.get(entry, "segmentation", path, where), width, height, path,
                          f"{where}.segmentation")
        entry_kind = kind
        if "is_part" in entry:
            is_part = parse.typed(entry["is_part"], bool, path, f"{where}.is_part")
            entry_kind = "part" if is_part else "object"
        prompts.add(text, entry_kind, rasterise(points, height, width), box, index, where)
    return LabelledFrame(name, image_name, height, width, prompts.labelled(), None, path)


def read_lerf_ovs(folder: str | Path, kind: str = "object", frame_size: parse.FrameSize | None = None
                  ) -> list[LabelledFrame]:
    """The labelled frames of a LERF-OVS label folder, in file-name order.

    `kind` is the kind of every prompt not marked `"is_part"`. `frame_size` (`align.frame_size_lookup`)
    checks each label's size against its scene frame's before any mask is made. Each bad file raises one
    `InputError` naming it and the entry.
    """
    if kind not in KINDS:
        raise InputError(f"kind must be one of {KINDS}, got {kind!r}")
    return parse.read_frames(folder, lambda path: _read_frame(path, kind, frame_size))


def _document(frame: LabelledFrame, mode: str, folder: Path, number: int | None) -> dict[str, Any]:
    entries = []
    for prompt in frame.prompts:
        if not prompt.mask.any():
            raise InputError(f"{folder}: frame {frame.name!r}: prompt {prompt.prompt!r} has an empty mask, "
                             f"which LERF-OVS polygons cannot express")
        polygons = mask_to_polygons(prompt.mask, mode)
        # every entry needs a box and a polygon: cycle the shorter list (a repeated polygon or box
        # changes neither the ORed mask nor the hit test, and the reader drops repeated boxes)
        for index in range(max(len(polygons), len(prompt.boxes))):
            entry = {"category": prompt.prompt, "bbox": list(prompt.boxes[index % len(prompt.boxes)]),
                     "segmentation": parse.int_list(polygons[index % len(polygons)])}
            if prompt.kind == "part":
                entry["is_part"] = True
            entries.append(entry)
    if number is None:
        return {"info": {"name": frame.image_name, "width": frame.width, "height": frame.height}, "objects": entries}
    return {"info": {"name": f"{langsplat_name(number)}.jpg", "frame": frame.name, "width": frame.width,
                     "height": frame.height}, "objects": entries}


def langsplat_name(number: int) -> str:
    """LangSplat's name of the frame `number` (1-based: the image's place among the scene's images sorted by
    name, as LERF names its frames): its evaluation takes frame_00012 to be image 11 of its renders."""
    return f"frame_{number:05d}"


def write_lerf_ovs(folder: str | Path, frames: Iterable[LabelledFrame], polygons: str = "exact",
                   numbers: Mapping[str, int] | None = None,
                   images: Mapping[str, np.ndarray] | None = None) -> list[Path]:
    """Write `folder/<name>.json` per frame in LangSplat's layout; returns the paths written.

    polygons: "exact" (reading back gives exactly the same masks) or "outline" (outer contours
    only; holes come back filled). Part prompts get `"is_part": true`; `camera` is not written.
    `numbers` ({frame name: 1-based number}) names the files as LangSplat's evaluation reads them
    (`langsplat_name`: frame_00012.json of image frame_00012.jpg, number - 1 being the frame's place among
    the scene's images), keeping the frame's own name in `info.frame`; `images` ({frame name: (H, W, 3)
    uint8 RGB}) writes each frame's picture beside its file as that JPEG (LangSplat draws on it).
    Every frame is converted before any file is written, so bad input leaves the folder as it was.
    Other files in `folder` are left alone (a stray `*.json` there would be read back too).
    """
    folder = Path(folder)
    if polygons not in POLYGON_MODES:
        raise InputError(f"polygons must be one of {POLYGON_MODES}, got {polygons!r}")
    numbers = dict(numbers or {})
    documents = [(langsplat_name(numbers[frame.name]) if frame.name in numbers else frame.name, frame.name,
                  _document(frame, polygons, folder, numbers.get(frame.name)))
                 for frame in parse.frames_to_write(frames, folder)]
    paths = []
    for stem, name, document in documents:
        paths.append(folder / f"{stem}.json")
        atomic.write_text(paths[-1], json.dumps(document, indent=1) + "\n")
        if images is not None and name in images:
            rgb = np.ascontiguousarray(np.asarray(images[name], dtype=np.uint8)[..., ::-1])  # cv2 writes BGR
            _, encoded = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, 95])
            atomic.write_bytes(folder / f"{stem}.jpg", encoded.tobytes())
    return paths
