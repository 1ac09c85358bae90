"""The containment tree on hand-made masks."""

import numpy as np
import pytest

from openhype.core.errors import InputError
from openhype.core.mask_tree import build_hierarchy, majority_filter, smallest_covering_mask

H, W = 40, 60


def box(y0, y1, x0, x1):
    mask = np.zeros((H, W), dtype=bool)
    mask[y0:y1, x0:x1] = True
    return mask


def test_nesting_gives_chain_and_immediate_parent_is_smallest():
    room = np.ones((H, W), dtype=bool)
    big = box(5, 35, 5, 55)
    middle = box(10, 30, 10, 30)
    small = box(12, 20, 12, 20)
    result = build_hierarchy(np.stack([room, small, big, middle]))
    # Ascending area: small, middle, big, room; source_index maps back to input order.
    assert result.source_index.tolist() == [1, 3, 2, 0]
    assert result.tree.parents == [[1, 2, 3], [2, 3], [3], []]
    assert result.tree.parent.tolist() == [1, 2, 3, -1]
    assert result.tree.children == [[], [0], [0, 1], [0, 1, 2]]
    assert result.tree.as_tree()[1] == {"parents": [2, 3], "children": [0]}


def test_duplicate_drops_the_larger_and_duplicate_of_a_parent():
    inner = box(10, 20, 10, 20)  # 100 px
    outer = box(5, 30, 5, 45)  # 1000 px
    outer_twin = outer.copy()
    outer_twin[5, 5:25] = False  # 980 px: IoU with outer 0.98
    outer_twin[29, 25:45] = True  # keep same bbox; still IoU > 0.95
    near_inner = inner.copy()
    near_inner[19, 10:14] = False  # 96 px, IoU 0.96 with inner
    result = build_hierarchy(np.stack([outer, inner, near_inner, outer_twin]))
    # near_inner is the smallest; inner is its duplicate (dropped). outer_twin (smaller of the
    # two outers) becomes the parent; outer duplicates that parent and is dropped.
    assert sorted(result.source_index.tolist()) == [2, 3]
    assert result.source_index.tolist() == [2, 3]
    assert result.tree.parents == [[1], []]


def test_partial_overlap_is_not_a_parent_but_majority_overlap_is():
    left = box(10, 30, 0, 30)  # 600 px
    shifted = box(10, 30, 20, 60)  # 800 px, holds 10/30 of left
    mostly = box(10, 30, 10, 60)  # 1000 px, holds 20/30 of left
    result = build_hierarchy(np.stack([left, shifted, mostly]))
    order = result.source_index.tolist()
    assert order == [0, 1, 2]
    assert result.tree.parents[0] == [2]  # shifted holds only a third of left
    assert result.tree.parents[1] == [2]  # shifted lies entirely inside mostly


def test_mask_inside_two_overlapping_others_gets_both_parents():
    a = box(5, 25, 5, 35)  # 600
    b = box(10, 35, 15, 50)  # 875
    child = box(12, 20, 18, 30)  # in both
    result = build_hierarchy(np.stack([a, b, child]))
    assert result.source_index.tolist() == [2, 0, 1]
    assert result.tree.parents[0] == [1, 2]
    assert result.tree.parent[0] == 1  # the smaller container
    assert result.tree.parents[1] == []  # a is only partly inside b (not > half)
    assert result.tree.children[1] == [0] and result.tree.children[2] == [0]


def test_majority_filter_removes_thin_lines_and_specks_and_keeps_blocks():
    masks = np.zeros((1, H, W), dtype=bool)
    masks[0, 5, 5:40] = True  # 1 px line: 3 of 9 at most
    masks[0, 20, 20] = True  # a speck
    masks[0, 10:16, 30:40] = True  # a block loses only its corners
    cleaned = majority_filter(masks)[0]
    assert not cleaned[5].any() and not cleaned[20, 20]
    assert cleaned[10:16, 30:40].sum() == 60 - 4
    assert cleaned.sum() == 56


def test_masks_empty_after_cleaning_are_dropped_and_all_empty_is_an_error():
    line = np.zeros((H, W), dtype=bool)
    line[3, :] = True
    result = build_hierarchy(np.stack([line, box(10, 20, 10, 20)]))
    assert result.source_index.tolist() == [1]
    with pytest.raises(InputError, match="no mask keeps 1 or more pixels after the 3x3 majority filter"):
        build_hierarchy(line[None])
    # min_area applies to the cleaned mask: the 10x10 box keeps 96 pixels.
    assert len(build_hierarchy(box(10, 20, 10, 20)[None], min_area=96).masks) == 1
    with pytest.raises(InputError, match="no mask keeps 97"):
        build_hierarchy(box(10, 20, 10, 20)[None], min_area=97)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((0, H, W), dtype=bool), "empty"),
    (np.zeros((H, W), dtype=bool), r"\(N, H, W\)"),
    (np.full((1, H, W), 0.5), "boolean"),
])
def test_bad_mask_stacks_raise_input_error(bad, message):
    with pytest.raises(InputError, match=message):
        build_hierarchy(bad)


def test_smallest_covering_mask():
    masks = np.stack([box(0, 5, 0, 5), box(0, 10, 0, 10)])
    index = smallest_covering_mask(masks)
    assert index[2, 2] == 0 and index[7, 7] == 1 and index[20, 20] == -1
