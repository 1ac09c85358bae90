"""ScanNet++ labels (the OpenHype release's layout): reading hand-written files, writer -> reader round trips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from openhype.core.errors import InputError
from openhype.core.labels import LabelledFrame, LabelledPrompt, read_scannetpp, write_scannetpp
from tests.openhype.core.labels.test_lerf_ovs import box_mask

CAMERA = {"model": "PINHOLE", "fx": 120.5, "fy": 120.5, "cx": 4.0, "cy": 3.0, "c2w": [[1, 0, 0, 0]] * 4}


def _png(path: Path, pixels: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(pixels).save(path)


def _json(path: Path, document) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(document))
    return path


def test_reads_masks_boxes_kinds_and_the_camera(tmp_path):
    seat = box_mask(6, 8, (1, 2, 5, 3))
    leg = box_mask(6, 8, (1, 4, 1, 5))
    other_leg = box_mask(6, 8, (5, 4, 5, 5))
    _png(tmp_path / "masks" / "seat.png", seat.astype(np.uint8) * 255)
    _png(tmp_path / "masks" / "leg_a.png", leg.astype(np.uint8))  # any nonzero value is inside
    _png(tmp_path / "masks" / "leg_b.png", other_leg.astype(np.uint8) * 7)
    path = _json(tmp_path / "DSC01234.json", {
        "info": {"name": "DSC01234.JPG", "width": 8, "height": 6, "camera": CAMERA, "scene": "0a5c013435"},
        "objects": [
            {"category": "chair", "bbox": [1, 2, 5, 3], "path_to_mask": "masks/seat.png", "is_part": False},
            {"category": "legs of the chair", "bbox": [1, 4, 1, 5], "path_to_mask": "masks/leg_a.png",
             "is_part": True},
            {"category": "legs of the chair", "bbox": [5, 4, 5, 5], "path_to_mask": "masks/leg_b.png",
             "is_part": True},
            {"category": "floor", "bbox": [0, 0, 7, 5.5], "path_to_mask": "masks/seat.png"},
        ]})
    [frame] = read_scannetpp(tmp_path)
    assert (frame.name, frame.image_name, frame.height, frame.width) == ("DSC01234", "DSC01234.JPG", 6, 8)
    assert frame.camera == CAMERA and frame.source == path
    chair, legs, floor = frame.prompts
    assert (chair.prompt, chair.kind, chair.boxes) == ("chair", "object", ((1, 2, 5, 3),))
    assert np.array_equal(chair.mask, seat)
    assert (legs.prompt, legs.kind, legs.boxes) == ("legs of the chair", "part", ((1, 4, 1, 5), (5, 4, 5, 5)))
    assert np.array_equal(legs.mask, leg | other_leg)
    assert floor.kind == "object" and floor.boxes == ((0, 0, 7, 5),)  # is_part absent: an object


@pytest.mark.parametrize("encoding", ["L", "1", "I;16", "P", "RGB", "RGBA", "LA"])
def test_mask_images_of_any_mode_read_nonzero_as_inside(tmp_path, encoding):
    mask = box_mask(6, 8, (2, 1, 6, 4)) & ~box_mask(6, 8, (4, 2, 4, 3))
    image = Image.fromarray(mask.astype(np.uint8) * 200)
    if encoding == "1":
        image = Image.fromarray(mask)
    elif encoding == "I;16":
        image = Image.fromarray(mask.astype(np.uint16) * 40000)
    elif encoding in ("RGB", "RGBA", "LA"):
        channels = {"RGB": 3, "RGBA": 4, "LA": 2}[encoding]
        pixels = np.zeros((6, 8, channels), dtype=np.uint8)
        pixels[..., 0 if encoding != "RGB" else 1] = mask * 90  # one colour channel set
        pixels[..., -1] = 255 if encoding != "RGB" else pixels[..., -1]  # opaque alpha everywhere
        image = Image.fromarray(pixels)
    elif encoding == "P":
        image = image.convert("P")
    assert image.mode == encoding
    (tmp_path / "m").mkdir()
    image.save(tmp_path / "m" / "mask.png")
    _json(tmp_path / "f.json", {"info": {"name": "f.jpg", "width": 8, "height": 6, "camera": {}},
                                "objects": [{"category": "box", "bbox": [2, 1, 6, 4], "path_to_mask": "m/mask.png"}]})
    assert np.array_equal(read_scannetpp(tmp_path)[0].prompts[0].mask, mask)


def _ring(height: int, width: int) -> np.ndarray:
    yy, xx = np.mgrid[:height, :width]
    radius = np.hypot(yy - height / 2, xx - width / 2)
    return (radius < min(height, width) / 2 - 1) & (radius > 2.5)


def test_round_trip_is_exact(tmp_path):
    h, w = 20, 30
    rng = np.random.default_rng(3)
    frames = [
        LabelledFrame("DSC00001", "DSC00001.JPG", h, w, (
            LabelledPrompt("lamp", "object", _ring(h, w), ((4, 1, 25, 18), (0, 0, 29, 19))),
            LabelledPrompt("shade of the lamp", "part", rng.random((h, w)) < 0.3, ((0, 0, 3, 3),)),
            LabelledPrompt("speck", "object", box_mask(h, w, (29, 19, 29, 19)), ((29, 19, 29, 19),)),
        ), camera=CAMERA),
        LabelledFrame("DSC00002", "DSC00002.JPG", h, w, (), camera={"anything": {"nested": [1, 2]}}),
        LabelledFrame("DSC00003", "DSC00003.png", 5, 4,
                      (LabelledPrompt("nothing", "object", np.zeros((5, 4), bool), ((0, 0, 3, 4),)),), camera={}),
    ]
    paths = write_scannetpp(tmp_path, frames)
    assert paths == [tmp_path / f"{f.name}.json" for f in frames]
    assert read_scannetpp(tmp_path) == frames


def test_written_files_have_the_release_layout(tmp_path):
    mask = box_mask(6, 8, (1, 1, 3, 3))
    frame = LabelledFrame("DSC00007", "DSC00007.JPG", 6, 8, (
        LabelledPrompt("cup", "object", mask, ((1, 1, 3, 3), (0, 0, 7, 5))),
        LabelledPrompt("rim of the cup", "part", mask & box_mask(6, 8, (0, 1, 7, 1)), ((1, 1, 3, 1),))))
    [path] = write_scannetpp(tmp_path, [frame])  # no camera: written as {}
    data = json.loads(path.read_text())
    assert data["info"] == {"name": "DSC00007.JPG", "width": 8, "height": 6, "camera": {}}
    assert [(e["category"], e["bbox"], e["path_to_mask"], e["is_part"]) for e in data["objects"]] == [
        ("cup", [1, 1, 3, 3], "masks/DSC00007/000.png", False),
        ("cup", [0, 0, 7, 5], "masks/DSC00007/000.png", False),
        ("rim of the cup", [1, 1, 3, 1], "masks/DSC00007/001.png", True)]
    with Image.open(tmp_path / "masks" / "DSC00007" / "000.png") as image:
        assert image.mode == "L" and image.size == (8, 6)
        assert np.array_equal(np.asarray(image), mask.astype(np.uint8) * 255)
    [back] = read_scannetpp(tmp_path)
    assert back.camera == {} and back.prompts == frame.prompts


def _frame(name="f", camera=None) -> LabelledFrame:
    mask = box_mask(6, 8, (1, 1, 3, 3))
    return LabelledFrame(name, f"{name}.jpg", 6, 8, (LabelledPrompt("cup", "object", mask, ((1, 1, 3, 3),)),),
                         camera=camera)


@pytest.mark.parametrize("frames, fragment", [
    ([_frame(camera={"K": np.eye(3)})], "camera cannot be written as JSON"),
    ([_frame(camera={"fx": float("nan")})], "camera cannot be written as JSON"),
    ([_frame(), _frame()], "appears twice"),
    ([{"name": "f"}], "not a LabelledFrame"),
])
def test_writer_rejects_bad_frames_and_writes_nothing(tmp_path, frames, fragment):
    folder = tmp_path / "out"
    with pytest.raises(InputError) as error:
        write_scannetpp(folder, [_frame("good")] + frames)
    assert fragment in str(error.value) and str(folder) in str(error.value)
    assert not folder.exists() or not any(folder.iterdir())
