"""Per-pixel supervision targets (`openhype.stages.supervision`)."""

import torch

from openhype.core.mask_tree import MaskTree
from openhype.stages.supervision import with_roots_at_origin


def test_a_views_root_takes_the_origin_as_its_target_only_when_asked():
    # masks in ascending area: 0 and 1 inside 2, 2 inside 3 (the whole view)
    tree = MaskTree(parents=[[2, 3], [2, 3], [3], []], children=[[], [], [0, 1], [0, 1, 2]])
    assert tree.view_roots().tolist() == [False, False, False, True]
    assert not MaskTree(parents=[[], []], children=[[], []]).view_roots().any()  # two roots: no view root
    assert not MaskTree(parents=[[]], children=[[]]).view_roots().any()
    targets = torch.arange(8, dtype=torch.float32).reshape(4, 2) + 1
    moved = with_roots_at_origin(targets, tree.view_roots(), "origin")
    assert moved[3].tolist() == [0, 0] and torch.equal(moved[:3], targets[:3]) and targets[3].tolist() == [7, 8]
    assert with_roots_at_origin(targets, tree.view_roots(), "extrapolated") is targets
