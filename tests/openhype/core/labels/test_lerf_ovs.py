"""LERF-OVS labels (LangSplat's layout): reading hand-written files, exact writer -> reader round trips."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import ndimage

from openhype.core.errors import InputError
from openhype.core.labels import (
    LabelledFrame,
    LabelledPrompt,
    mask_to_polygons,
    rasterise,
    read_lerf_ovs,
    write_lerf_ovs,
)
from openhype.core.labels.lerf_ovs import _row_runs


def _write(folder: Path, name: str, document) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(document if isinstance(document, str) else json.dumps(document))
    return path


def box_mask(height: int, width: int, *boxes) -> np.ndarray:
    """(H, W) bool, True inside the inclusive (x0, y0, x1, y1) boxes."""
    mask = np.zeros((height, width), dtype=bool)
    for x0, y0, x1, y1 in boxes:
        mask[y0:y1 + 1, x0:x1 + 1] = True
    return mask


def _langsplat_masks(path: Path) -> dict[str, np.ndarray]:
    """The category masks of a file as LangSplat's evaluation builds them (an independent reading)."""
    data = json.loads(path.read_text())
    height, width = data["info"]["height"], data["info"]["width"]
    masks: dict[str, np.ndarray] = {}
    for entry in data["objects"]:
        canvas = np.zeros((height, width), dtype=np.uint8)
        cv2.fillPoly(canvas, [np.asarray(entry["segmentation"], dtype=np.int32)], 1)
        masks[entry["category"]] = masks.get(entry["category"], np.zeros((height, width), bool)) | (canvas != 0)
    return masks


# --- reading hand-written files ---------------------------------------------------------------

def test_reads_polygons_and_unions_repeated_categories(tmp_path):
    path = _write(tmp_path, "frame_00001.json", {
        "info": {"name": "frame_00001.jpg", "width": 8, "height": 6},
        "objects": [
            {"category": "mug", "bbox": [1, 1, 4, 3], "segmentation": [[1, 1], [4, 1], [4, 3], [1, 3]]},
            {"category": "spoon", "bbox": [0, 0, 4, 4], "segmentation": [[0, 0], [4, 0], [0, 4]]},
            {"category": "mug", "bbox": [6, 4, 7, 5], "segmentation": [[6, 4], [7, 4], [7, 5], [6, 5]]},
        ]})
    (tmp_path / "frame_00001.jpg").write_bytes(b"not needed")
    [frame] = read_lerf_ovs(tmp_path)
    assert (frame.name, frame.image_name, frame.height, frame.width) == ("frame_00001", "frame_00001.jpg", 6, 8)
    assert frame.source == path and frame.camera is None
    assert [p.prompt for p in frame.prompts] == ["mug", "spoon"]
    mug, spoon = frame.prompts
    assert mug.kind == spoon.kind == "object"
    assert np.array_equal(mug.mask, box_mask(6, 8, (1, 1, 4, 3), (6, 4, 7, 5)))
    assert mug.boxes == ((1, 1, 4, 3), (6, 4, 7, 5))
    # the triangle: x + y <= 4, its edges included
    expected = np.add.outer(np.arange(6), np.arange(8)) <= 4
    expected[:, 5:] = False
    expected[5:, :] = False
    assert np.array_equal(spoon.mask, expected)


def test_fractions_truncate_vertices_and_keep_the_pixels_of_boxes(tmp_path):
    _write(tmp_path, "frame_00002.json", {
        "info": {"name": "frame_00002.jpg", "width": 8.0, "height": 6},
        "objects": [{"category": "mug", "bbox": [0.5, 1.2, 3.7, 2.0],
                     "segmentation": [[1.9, 1.9], [4.7, 1.2], [4.2, 3.99], [1.5, 3.5]]}]})
    [frame] = read_lerf_ovs(tmp_path)
    assert frame.width == 8 and isinstance(frame.width, int)
    [mug] = frame.prompts
    # vertices cast to int32 (toward zero): the rectangle (1, 1)-(4, 3)
    assert np.array_equal(mug.mask, box_mask(6, 8, (1, 1, 4, 3)))
    # LangSplat hits pixel x when 0.5 <= x <= 3.7: x = 1..3; y = 2 only
    assert mug.boxes == ((1, 2, 3, 2),)


def test_coordinates_within_one_pixel_of_the_image_are_clipped(tmp_path):
    _write(tmp_path, "frame_00003.json", {
        "info": {"name": "frame_00003.jpg", "width": 8, "height": 6},
        "objects": [{"category": "table", "bbox": [-1, -0.5, 8, 6],
                     "segmentation": [[-1, -1], [8, -1], [8, 2], [-0.5, 2]]},
                    {"category": "table", "bbox": [2, 2, 7.5, 5.9], "segmentation": [[2, 2], [7, 2], [7, 5]]}]})
    [frame] = read_lerf_ovs(tmp_path)
    [table] = frame.prompts
    assert table.boxes == ((0, 0, 7, 5), (2, 2, 7, 5))
    top = box_mask(6, 8, (0, 0, 7, 2))
    assert np.array_equal(table.mask[:3], top[:3]) and table.mask[3:].sum() > 0


def test_bbox_may_be_two_corner_points(tmp_path):
    _write(tmp_path, "f.json", {"info": {"name": "f.jpg", "width": 8, "height": 6},
                                "objects": [{"category": "mug", "bbox": [[1, 1], [4, 3]],
                                             "segmentation": [[1, 1], [4, 1], [4, 3]]}]})
    assert read_lerf_ovs(tmp_path)[0].prompts[0].boxes == ((1, 1, 4, 3),)


def test_kinds_default_to_object_and_follow_is_part(tmp_path):
    _write(tmp_path, "frame_00001.json", {
        "info": {"name": "frame_00001.jpg", "width": 8, "height": 6},
        "objects": [{"category": "mug", "bbox": [1, 1, 4, 3], "segmentation": [[1, 1], [4, 1], [4, 3]]},
                    {"category": "handle", "bbox": [4, 1, 5, 3], "is_part": True,
                     "segmentation": [[4, 1], [5, 1], [5, 3]]},
                    {"category": "lid", "bbox": [1, 0, 4, 0], "is_part": False,
                     "segmentation": [[1, 0], [4, 0], [4, 0]]}]})
    kinds = {p.prompt: p.kind for p in read_lerf_ovs(tmp_path)[0].prompts}
    assert kinds == {"mug": "object", "handle": "part", "lid": "object"}
    as_parts = {p.prompt: p.kind for p in read_lerf_ovs(tmp_path, kind="part")[0].prompts}
    assert as_parts == {"mug": "part", "handle": "part", "lid": "object"}
    with pytest.raises(InputError):
        read_lerf_ovs(tmp_path, kind="thing")


def test_frames_come_in_file_order_named_by_their_image(tmp_path):
    for file_name, image in (("b.json", "frame_00002.jpg"), ("a.json", "images/frame_00007.jpg")):
        _write(tmp_path, file_name, {"info": {"name": image, "width": 4, "height": 3}, "objects": []})
    frames = read_lerf_ovs(tmp_path)
    assert [(f.name, f.image_name, f.prompts) for f in frames] == [
        ("frame_00007", "images/frame_00007.jpg", ()), ("frame_00002", "frame_00002.jpg", ())]
    assert [f.source.name for f in frames] == ["a.json", "b.json"]


def test_repeated_boxes_are_kept_once(tmp_path):
    entry = {"category": "mug", "bbox": [1, 1, 4, 3], "segmentation": [[1, 1], [4, 1], [4, 3]]}
    _write(tmp_path, "f.json", {"info": {"name": "f.jpg", "width": 8, "height": 6},
                                "objects": [entry, {**entry, "bbox": [0, 0, 1, 1]}, entry]})
    assert read_lerf_ovs(tmp_path)[0].prompts[0].boxes == ((1, 1, 4, 3), (0, 0, 1, 1))


# --- masks for the round trips ----------------------------------------------------------------

def _disc(height, width, centre, radius) -> np.ndarray:
    canvas = np.zeros((height, width), dtype=np.uint8)
    cv2.circle(canvas, centre, radius, 1, -1)
    return canvas != 0


def _shapes() -> dict[str, np.ndarray]:
    h, w = 24, 32
    shapes = {}
    shapes["single pixel"] = box_mask(h, w, (5, 7, 5, 7))
    shapes["corner pixels"] = box_mask(h, w, (0, 0, 0, 0), (w - 1, h - 1, w - 1, h - 1), (w - 1, 0, w - 1, 0))
    shapes["full image"] = np.ones((h, w), dtype=bool)
    shapes["thin lines"] = box_mask(h, w, (2, 3, 20, 3), (25, 1, 25, 20), (2, 10, 3, 10))
    diagonal = np.zeros((h, w), dtype=bool)
    diagonal[np.arange(15), np.arange(15) + 3] = True  # 8-connected only
    diagonal[np.arange(10) + 5, 28 - np.arange(10)] = True
    shapes["diagonals"] = diagonal
    shapes["thin L and comb"] = box_mask(h, w, (1, 1, 1, 15), (1, 15, 12, 15), (16, 2, 30, 2),
                                        (16, 2, 16, 9), (20, 2, 20, 9), (24, 2, 24, 9), (28, 2, 28, 9))
    shapes["checkerboard"] = (np.add.outer(np.arange(h), np.arange(w)) % 2 == 0) & box_mask(h, w, (4, 4, 13, 11))
    shapes["components"] = box_mask(h, w, (0, 0, 3, 3), (10, 5, 12, 20), (20, 15, 31, 23)) | _disc(h, w, (24, 6), 4)
    shapes["ring"] = _disc(h, w, (16, 12), 10) & ~_disc(h, w, (16, 12), 4)
    shapes["one-pixel hole"] = box_mask(h, w, (3, 3, 9, 9)) & ~box_mask(h, w, (6, 6, 6, 6))
    cheese = box_mask(h, w, (1, 1, 30, 22))
    for x, y in ((5, 5), (12, 4), (20, 8), (26, 15), (8, 17), (16, 14), (16, 15)):
        cheese[y, x] = False
    cheese &= ~box_mask(h, w, (3, 10, 6, 12))
    shapes["many holes"] = cheese
    island = _disc(h, w, (16, 12), 11) & ~_disc(h, w, (16, 12), 7)
    island |= box_mask(h, w, (15, 11, 17, 13))
    shapes["island in a hole"] = island
    diagonal_hole = box_mask(h, w, (2, 2, 8, 8))
    diagonal_hole[[4, 5], [4, 5]] = False  # a hole made of two diagonal pixels: two holes in 4-connectivity
    shapes["diagonal hole"] = diagonal_hole
    spiral = np.zeros((h, w), dtype=bool)
    spiral[1, 1:31] = spiral[1:23, 30] = spiral[22, 2:31] = spiral[3:23, 2] = True
    spiral[3, 2:28] = spiral[3:20, 27] = spiral[19, 5:28] = spiral[6:20, 5] = spiral[6, 5:24] = True
    shapes["spiral"] = spiral
    shapes["frame touching the border"] = ~box_mask(h, w, (1, 1, w - 2, h - 2))
    return shapes


SHAPES = _shapes()


def _random_masks(count: int) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    masks = []
    for index in range(count):
        mask = rng.random((12, 16)) < rng.uniform(0.2, 0.8)
        if index % 2:  # blobs with holes rather than salt
            mask = cv2.dilate(mask.astype(np.uint8), np.ones((2, 2), np.uint8)) != 0
        masks.append(mask if mask.any() else ~mask)
    return masks


def _prompt(text: str, mask: np.ndarray, kind: str = "object") -> LabelledPrompt:
    ys, xs = np.nonzero(mask)
    return LabelledPrompt(text, kind, mask, ((int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())),))


# --- exact round trips ------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(SHAPES))
def test_exact_polygons_reproduce_the_mask(name):
    mask = SHAPES[name]
    polygons = mask_to_polygons(mask)
    union = np.zeros(mask.shape, dtype=bool)
    for polygon in polygons:
        assert polygon.ndim == 2 and polygon.shape[1] == 2 and len(polygon) >= 3
        assert (polygon >= 0).all() and (polygon[:, 0] < mask.shape[1]).all() and (polygon[:, 1] < mask.shape[0]).all()
        union |= rasterise(polygon, *mask.shape)
    assert np.array_equal(union, mask)


def test_a_ring_is_cut_into_two_polygons_and_a_disc_is_one():
    assert len(mask_to_polygons(SHAPES["ring"])) == 2
    assert len(mask_to_polygons(_disc(24, 32, (16, 12), 10))) == 1


def test_random_masks_round_trip_exactly(tmp_path):
    prompts = tuple(_prompt(f"thing {i}", mask, "part" if i % 3 == 0 else "object")
                    for i, mask in enumerate(_random_masks(40)))
    frame = LabelledFrame("frame_00001", "frame_00001.jpg", 12, 16, prompts)
    [path] = write_lerf_ovs(tmp_path, [frame])
    assert read_lerf_ovs(tmp_path) == [frame]
    reference = _langsplat_masks(path)
    assert all(np.array_equal(reference[p.prompt], p.mask) for p in prompts)


def test_shapes_round_trip_exactly_through_files(tmp_path):
    frames = []
    for index, (name, mask) in enumerate(sorted(SHAPES.items())):
        others = ~mask if (~mask).any() else SHAPES["single pixel"]
        prompts = (_prompt(name, mask), _prompt(f"not {name}", others, "part"))
        frames.append(LabelledFrame(f"frame_{index:05d}", f"frame_{index:05d}.jpg", *mask.shape, prompts))
    paths = write_lerf_ovs(tmp_path, frames)
    assert [p.name for p in paths] == [f"{f.name}.json" for f in frames]
    back = read_lerf_ovs(tmp_path)
    assert back == frames
    for frame, path in zip(frames, paths):  # and as LangSplat's own evaluation would read them
        reference = _langsplat_masks(path)
        assert all(np.array_equal(reference[p.prompt], p.mask) for p in frame.prompts)


def test_boxes_and_polygons_are_paired_by_cycling(tmp_path):
    one_blob = box_mask(6, 8, (1, 1, 3, 3))
    three_blobs = box_mask(6, 8, (0, 0, 0, 0), (3, 3, 4, 4), (7, 5, 7, 5))
    boxes = ((1, 1, 3, 3), (0, 0, 7, 5), (2, 2, 2, 2))
    frame = LabelledFrame("f", "f.png", 6, 8, (LabelledPrompt("mug", "object", one_blob, boxes),
                                              LabelledPrompt("crumbs", "part", three_blobs, ((0, 0, 7, 5),))))
    [path] = write_lerf_ovs(tmp_path, [frame])
    entries = json.loads(path.read_text())["objects"]
    assert [e["category"] for e in entries] == ["mug"] * 3 + ["crumbs"] * 3
    assert [e["bbox"] for e in entries[:3]] == [list(b) for b in boxes]
    assert read_lerf_ovs(tmp_path) == [frame]


def test_written_files_have_the_real_layout(tmp_path):
    mask = SHAPES["components"]
    frame = LabelledFrame("frame_00042", "frame_00042.jpg", *mask.shape,
                          (_prompt("tea cup", mask), _prompt("handle", SHAPES["single pixel"], "part")),
                          camera={"fx": 1.0})
    [path] = write_lerf_ovs(tmp_path, [frame])
    assert path == tmp_path / "frame_00042.json"
    data = json.loads(path.read_text())
    assert set(data) == {"info", "objects"}
    assert data["info"] == {"name": "frame_00042.jpg", "width": 32, "height": 24}
    for entry in data["objects"]:
        expected = {"category", "bbox", "segmentation"} | ({"is_part"} if entry["category"] == "handle" else set())
        assert set(entry) == expected
        assert all(isinstance(v, int) for v in entry["bbox"])
        assert all(len(point) == 2 and all(isinstance(v, int) for v in point) for point in entry["segmentation"])
    assert sum(e["category"] == "tea cup" for e in data["objects"]) == 4  # one entry per component
    [back] = read_lerf_ovs(tmp_path)
    assert back.camera is None and back.prompts == frame.prompts  # LERF-OVS has no camera entry


def test_outline_polygons_fill_holes(tmp_path):
    masks = {name: SHAPES[name] for name in ("ring", "many holes", "island in a hole", "components", "thin lines")}
    frame = LabelledFrame("f", "f.jpg", 24, 32, tuple(_prompt(name, mask) for name, mask in masks.items()))
    write_lerf_ovs(tmp_path, [frame], polygons="outline")
    [back] = read_lerf_ovs(tmp_path)
    for name, mask in masks.items():
        assert np.array_equal(back.prompt(name).mask, ndimage.binary_fill_holes(mask)), name
    assert not np.array_equal(back.prompt("ring").mask, masks["ring"])


def test_row_runs_fallback_is_exact():
    for mask in _random_masks(6) + [SHAPES["ring"]]:
        union = np.zeros(mask.shape, dtype=bool)
        for run in _row_runs(mask):
            union |= rasterise(run, *mask.shape)
        assert np.array_equal(union, mask)


# --- writer input errors ----------------------------------------------------------------------

def _frame(name="f", image_name="f.jpg", mask=None) -> LabelledFrame:
    mask = SHAPES["single pixel"] if mask is None else mask
    return LabelledFrame(name, image_name, *mask.shape, (LabelledPrompt("mug", "object", mask, ((0, 0, 1, 1),)),))


@pytest.mark.parametrize("frames, fragment", [
    ([_frame(mask=np.zeros((24, 32), bool))], "empty mask"),
    ([_frame(), _frame(image_name="f.png")], "appears twice"),
    ([_frame(".", "..jpg")], "cannot be a file name"),
    ([_frame("a\\b", "a\\b.jpg")], "cannot be a file name"),
    (["frame_00001"], "not a LabelledFrame"),
])
def test_writer_rejects_bad_frames_and_writes_nothing(tmp_path, frames, fragment):
    folder = tmp_path / "out"
    with pytest.raises(InputError) as error:
        write_lerf_ovs(folder, [_frame("good", "good.jpg")] + frames)
    assert fragment in str(error.value) and str(folder) in str(error.value)
    assert not folder.exists() or not any(folder.iterdir())


def test_writer_rejects_an_unknown_polygon_mode(tmp_path):
    with pytest.raises(InputError):
        write_lerf_ovs(tmp_path, [_frame()], polygons="simple")
    with pytest.raises(InputError):
        mask_to_polygons(SHAPES["ring"], "simple")
