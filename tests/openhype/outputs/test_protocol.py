"""The evaluation protocol against hand computations on small maps."""

import numpy as np
import pytest

from openhype.core.config import QueryConfig
from openhype.outputs.protocol import Protocol, hit, iou, localisation_peaks, normalised, segment, summarise


def test_filter_sizes_scale_with_width_and_are_recorded():
    assert Protocol.for_width(979, QueryConfig()).box_filter == 30
    assert Protocol.for_width(979, QueryConfig()).mode_filter == 7
    small = Protocol.for_width(192, QueryConfig())
    assert (small.box_filter, small.mode_filter) == (6, 1)
    assert Protocol.for_width(20, QueryConfig()).box_filter == 1
    card = small.card()
    assert card["box_filter"] == 6 and card["threshold"] == 0.4 and card["steps"] == 20
    assert card["canonical_phrases"] == ["object", "things", "stuff", "texture"]


def _protocol(box, mode, threshold=0.4):
    return Protocol(20, "softmax", ("object",), 10.0, threshold, box, mode, 8)


def test_normalisation_and_threshold_by_hand():
    relevancy = np.array([[0.0, 0.2, 0.4, 0.6, 0.8, 1.0]])
    # box 1: smoothing is the identity; min-max gives the same map; x2-1 and clip: [0,0,0,0.2,0.6,1]
    expected = np.array([[0.0, 0.0, 0.0, 0.2, 0.6, 1.0]])
    np.testing.assert_allclose(normalised(relevancy, _protocol(1, 1)), expected, atol=1e-8)
    assert segment(relevancy, _protocol(1, 1)).tolist() == [[False, False, False, False, True, True]]


def test_box_filter_by_hand():
    relevancy = np.zeros((1, 5))
    relevancy[0, 2] = 3.0
    # 3-wide box (border pixels repeated): [0, 1, 1, 1, 0]; smoothed = 0.5 (R + box) = [0, .5, 2, .5, 0]
    # min-max: [0, .25, 1, .25, 0]; x2-1, clip: [0, 0, 1, 0, 0]
    np.testing.assert_allclose(normalised(relevancy, _protocol(3, 1)), [[0, 0, 1, 0, 0]], atol=1e-8)


def test_mode_filter_removes_isolated_pixels_and_fills_holes():
    relevancy = np.zeros((9, 9))
    relevancy[1:6, 1:6] = 1.0
    relevancy[3, 3] = 0.0  # a hole
    relevancy[7, 8] = 1.0  # a speck, away from the block
    before = normalised(relevancy, _protocol(1, 3)) > 0.4
    assert not before[3, 3] and before[7, 8]
    mask = segment(relevancy, _protocol(1, 3))
    assert mask[3, 3] and not mask[7, 8] and mask[2:5, 2:5].all()
    assert not mask[1, 1]  # a block corner has 4 of 9 votes


def test_localisation_and_metrics():
    relevancy = np.zeros((6, 6))
    relevancy[4, 1] = 1.0
    peaks = localisation_peaks(relevancy, _protocol(1, 1))
    assert peaks.sum() == 1 and peaks[4, 1]
    assert hit(peaks, (0, 3, 2, 5)) and hit(peaks, (1, 4, 1, 4)) and not hit(peaks, (2, 0, 5, 5))
    flat = localisation_peaks(np.full((6, 6), 0.3), _protocol(3, 1))
    assert not flat.any() and not hit(flat, (0, 0, 5, 5))
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[:2] = True
    b[1:3] = True
    assert iou(a, b) == pytest.approx(100 * 4 / 12)
    assert iou(a, np.zeros_like(a)) == 0.0
    summary = summarise([{"kind": "object", "iou": 50.0, "hit": True}, {"kind": "part", "iou": 10.0, "hit": False}])
    assert summary["overall"] == {"miou": 30.0, "acc": 50.0, "count": 2}
    assert summary["part"]["acc"] == 0.0
