"""LabelledPrompt / LabelledFrame: validation, equality, and compatibility with PromptAnnotation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from openhype.core.errors import InputError
from openhype.core.labels import LabelledFrame, LabelledPrompt, boxes_of, hit_any


def _mask(height=4, width=5) -> np.ndarray:
    mask = np.zeros((height, width), dtype=bool)
    mask[1:3, 1:4] = True
    return mask


def test_prompt_stores_a_read_only_bool_copy_and_int_boxes():
    source = _mask().astype(np.uint8)
    prompt = LabelledPrompt("mug", "object", source, [np.array([1, 1, 3, 2]), (0, 0, 0.0, 0)])
    source[:] = 0
    assert prompt.mask.dtype == bool and prompt.mask.sum() == 6
    assert not prompt.mask.flags.writeable
    assert prompt.boxes == ((1, 1, 3, 2), (0, 0, 0, 0))
    assert all(type(v) is int for box in prompt.boxes for v in box)


def test_equality_compares_masks_by_value_and_ignores_source():
    a = LabelledPrompt("mug", "object", _mask(), ((1, 1, 3, 2),))
    b = LabelledPrompt("mug", "object", _mask().copy(), ((1, 1, 3, 2),))
    other = _mask()
    other[0, 0] = True
    assert a == b
    assert a != LabelledPrompt("mug", "object", other, ((1, 1, 3, 2),))
    assert a != LabelledPrompt("mug", "part", _mask(), ((1, 1, 3, 2),))
    first = LabelledFrame("frame_1", "frame_1.jpg", 4, 5, (a,), source=Path("x.json"))
    assert first == LabelledFrame("frame_1", "frame_1.jpg", 4, 5, (b,))
    assert first.prompt("mug") is a
    with pytest.raises(KeyError):
        first.prompt("cup")


@pytest.mark.parametrize("prompt, kind, mask, boxes, fragment", [
    ("", "object", _mask(), ((0, 0, 1, 1),), "non-empty"),
    ("  ", "object", _mask(), ((0, 0, 1, 1),), "non-empty"),
    ("mug", "thing", _mask(), ((0, 0, 1, 1),), "kind"),
    ("mug", "object", np.zeros(5, bool), ((0, 0, 1, 1),), "(H, W)"),
    ("mug", "object", np.zeros((0, 5), bool), ((0, 0, 1, 1),), "(H, W)"),
    ("mug", "object", _mask(), (), "at least one box"),
    ("mug", "object", _mask(), ((2, 0, 1, 1),), "inclusive box"),
    ("mug", "object", _mask(), ((0, 0, 5, 1),), "inclusive box"),
    ("mug", "object", _mask(), ((0, 0, 4, 4),), "inclusive box"),
    ("mug", "object", _mask(), ((-1, 0, 1, 1),), "inclusive box"),
    ("mug", "object", _mask(), ((0, 0, 1.5, 1),), "four integers"),
    ("mug", "object", _mask(), ((0, 0, 1),), "four integers"),
    ("mug", "object", _mask(), ("0011",), "four integers"),
    ("mug", "object", _mask(), ((True, 0, 1, 1),), "four integers"),
])
def test_bad_prompts_raise_input_error(prompt, kind, mask, boxes, fragment):
    with pytest.raises(InputError) as error:
        LabelledPrompt(prompt, kind, mask, boxes)
    assert fragment in str(error.value)


def test_bad_frames_raise_input_error():
    prompt = LabelledPrompt("mug", "object", _mask(), ((1, 1, 3, 2),))
    cases = [
        (dict(name="", image_name="frame_1.jpg"), "name"),
        (dict(image_name="other.jpg"), "stem"),
        (dict(height=0), "height"),
        (dict(width=True), "width"),
        (dict(height=5), "mask of prompt 'mug' is 5x4"),
        (dict(prompts=(prompt, prompt)), "appears twice"),
        (dict(prompts=("mug",)), "LabelledPrompt"),
        (dict(camera=[1, 2]), "camera"),
    ]
    for change, fragment in cases:
        arguments = dict(name="frame_1", image_name="frame_1.jpg", height=4, width=5, prompts=(prompt,))
        arguments.update(change)
        with pytest.raises(InputError) as error:
            LabelledFrame(**arguments)
        assert fragment in str(error.value), (change, str(error.value))


def test_hit_any_is_inclusive_and_tries_every_box():
    peaks = np.zeros((6, 8), dtype=bool)
    peaks[4, 7] = True
    assert hit_any(peaks, [(0, 0, 1, 1), (7, 4, 7, 4)])
    assert hit_any(peaks, [(5, 2, 7, 4)])
    assert not hit_any(peaks, [(0, 0, 6, 5), (7, 0, 7, 3)])
    assert not hit_any(peaks, [])


def test_prompt_annotations_convert_and_share_the_box_helper():
    from openhype.core.data.synthetic_info import PromptAnnotation

    annotation = PromptAnnotation("legs of the red chair", "part", 3, 7, _mask(), (1, 1, 3, 2))
    prompt = LabelledPrompt.from_annotation(annotation)
    assert (prompt.prompt, prompt.kind, prompt.boxes) == ("legs of the red chair", "part", ((1, 1, 3, 2),))
    assert np.array_equal(prompt.mask, annotation.mask)
    assert boxes_of(annotation) == ((1, 1, 3, 2),) == boxes_of(prompt)
    for field in ("prompt", "kind", "mask"):  # what the evaluation loop reads from either
        assert hasattr(prompt, field) and hasattr(annotation, field)
