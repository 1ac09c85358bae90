"""match_frames (label frames to scene frame names) and the label-size protocol helpers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from openhype.core.errors import InputError
from openhype.core.labels import LabelledFrame, LabelledPrompt, match_frames, protocol_size, resize_relevancy


def _frame(name: str, source: str | None = None, height: int = 4, width: int = 6) -> LabelledFrame:
    mask = np.zeros((height, width), dtype=bool)
    mask[0, 0] = True
    prompt = LabelledPrompt("mug", "object", mask, ((0, 0, 0, 0),))
    return LabelledFrame(name, f"{name}.jpg", height, width, (prompt,), None,
                         None if source is None else Path(source))


def test_match_frames_by_name_then_by_stem_in_label_order():
    labels = [_frame("frame_00003"), _frame("frame_00001")]
    matched = match_frames(labels, ["frame_00001", "frame_00002", "frame_00003"])
    assert list(matched) == ["frame_00003", "frame_00001"]
    assert matched["frame_00001"] is labels[1]
    by_stem = match_frames(labels, ["frame_00001.png", "frame_00003.jpg", "frame_00002.jpg"])
    assert list(by_stem) == ["frame_00003.jpg", "frame_00001.png"]
    assert match_frames([], ["a"]) == {}


def test_match_frames_prefers_the_exact_name():
    label = _frame("IMG_1")
    assert list(match_frames([label], ["IMG_1.jpg", "IMG_1"])) == ["IMG_1"]


def test_a_label_whose_frame_the_scene_lacks_names_its_file():
    labels = [_frame("frame_00001", "labels/frame_00001.json"), _frame("frame_00009", "labels/frame_00009.json")]
    with pytest.raises(InputError) as error:
        match_frames(labels, ["frame_00001", "frame_00002"])
    message = str(error.value)
    assert message.startswith("labels/frame_00009.json:") and "'frame_00009'" in message


def test_an_ambiguous_stem_names_the_label_file():
    with pytest.raises(InputError) as error:
        match_frames([_frame("a", "lab/a.json")], ["a.jpg", "a.png"])
    assert str(error.value).startswith("lab/a.json:") and "several" in str(error.value)


def test_protocol_size_is_the_label_size():
    assert protocol_size(_frame("a", height=7, width=9)) == (7, 9)


def test_resize_relevancy_is_bilinear_with_centred_pixels():
    relevancy = np.array([[0.0, 1.0], [2.0, 3.0]])
    resized = resize_relevancy(relevancy, 4, 4)
    assert resized.shape == (4, 4) and resized.dtype == np.float64
    # centres of the 4 output pixels map to input x = -0.25, 0.25, 0.75, 1.25 (edges replicated)
    weights = np.array([0.0, 0.25, 0.75, 1.0])
    expected = 2.0 * weights[:, None] + weights[None, :]
    np.testing.assert_allclose(resized, expected, atol=1e-6)


def test_resize_relevancy_shapes_and_dtypes():
    rng = np.random.default_rng(0)
    relevancy = rng.random((30, 40)).astype(np.float32)
    down = resize_relevancy(relevancy, 15, 20)
    assert down.shape == (15, 20) and down.dtype == np.float32
    np.testing.assert_allclose(down, relevancy.reshape(15, 2, 20, 2).mean(axis=(1, 3)), atol=1e-6)
    same = resize_relevancy(relevancy, 30, 40)
    assert np.array_equal(same, relevancy) and same is not relevancy
    assert resize_relevancy(np.ones((3, 5), dtype=np.int64), 6, 10).dtype == np.float64


@pytest.mark.parametrize("relevancy, height, width", [
    (np.zeros(5), 2, 2), (np.zeros((0, 3)), 2, 2), (np.zeros((2, 2, 3)), 2, 2),
    (np.zeros((2, 2)), 0, 2), (np.zeros((2, 2)), 2, -1), (np.zeros((2, 2)), 2.5, 2), (np.zeros((2, 2)), True, 2),
])
def test_resize_relevancy_rejects_bad_input(relevancy, height, width):
    with pytest.raises(InputError):
        resize_relevancy(relevancy, height, width)
