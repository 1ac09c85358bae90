"""One image's masks read from their bits a chunk at a time (`openhype.core.mask_data.ImageMasks`)."""

import numpy as np
import pytest

from openhype.core import mask_data
from openhype.core.mask_data import ImageMasks
from openhype.core.mask_tree import MaskTree, smallest_covering_mask


def _record(masks: np.ndarray) -> ImageMasks:
    count = len(masks)
    return ImageMasks(name="frame", split="train", masks_packed=np.packbits(masks.reshape(-1)),
                      mask_shape=masks.shape, features=np.zeros((count, 4), dtype=np.float32),
                      tree=MaskTree([[] for _ in range(count)], [[] for _ in range(count)]),
                      levels=["part"] * count, region_ids=np.zeros(count, dtype=np.int64), descriptions=[""] * count)


@pytest.fixture
def nested_masks():
    """9 masks of 7 x 5 pixels (35 bits each, so no mask starts on a byte), in ascending area."""
    generator = np.random.default_rng(3)
    masks = generator.random((9, 7, 5)) < np.linspace(0.1, 0.7, 9)[:, None, None]
    return masks[np.argsort(masks.reshape(9, -1).sum(1), kind="stable")]


@pytest.mark.parametrize("chunk_bytes", [1, 70, 1 << 20])  # one mask a chunk, two, every mask
def test_chunked_passes_match_the_whole_stack(nested_masks, chunk_bytes, monkeypatch):
    monkeypatch.setattr(mask_data, "CHUNK_BYTES", chunk_bytes)
    record = _record(nested_masks)
    np.testing.assert_array_equal(record.masks, nested_masks)
    np.testing.assert_array_equal(record.unpacked(3, 6), nested_masks[3:6])
    chunks = list(record.mask_chunks())
    assert [start for start, _ in chunks] == list(np.cumsum([0] + [len(c) for _, c in chunks[:-1]]))
    np.testing.assert_array_equal(np.concatenate([chunk for _, chunk in chunks]), nested_masks)
    np.testing.assert_array_equal(record.pixel_counts(), nested_masks.reshape(9, -1).sum(1))
    smallest = record.smallest_covering()
    assert smallest.dtype == np.int32
    np.testing.assert_array_equal(smallest, smallest_covering_mask(nested_masks))


def test_masks_are_not_kept_unpacked(nested_masks):
    record = _record(nested_masks)
    assert record.masks is not record.masks and "masks" not in vars(record)
