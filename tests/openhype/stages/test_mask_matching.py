"""Masks matched across views through depth, and the consensus of their targets (`openhype.stages.mask_matching`)."""

import numpy as np
import pytest
import torch

from benchmarks.probes.tracks import track_edges
from openhype.cli import main
from openhype.core.run_store import RunStore
from openhype.stages.mask_matching import (
    ViewGeometry,
    consensus_targets,
    nearest_pairs,
    scored_matches,
    track_targets,
    tracks,
    view_overlaps,
)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """Preprocessed (ground-truth masks) views at 96x72: the tiny run's 48x36 masks of 20-30 pixels are
    too small to tell a group from the one part of it another view sees."""
    root = tmp_path_factory.mktemp("matching")
    assert main(["synth", str(root / "scene"), "--train-views", "5", "--test-views", "1", "--width", "96",
                 "--height", "72", "--set", "synth.surface_points=1500", "--quiet"]) == 0
    assert main(["preprocess", str(root / "scene"), str(root / "run"), "--quiet"]) == 0
    return root / "run"


def ground_truth_views(store: RunStore) -> tuple[list[ViewGeometry], list[tuple[str, int]]]:
    """The train views of a synthetic run with the ray-cast depth, and each mask's (level, region id)."""
    scene, records = store.scene(), store.mask_data(splits=("train",)).train
    views, regions = [], []
    for record in records:
        frame = scene.frame(record.name)
        depth = torch.from_numpy(scene.synthetic.load_depth(frame))
        depth = torch.where(torch.isfinite(depth), depth, torch.zeros_like(depth))
        views.append(ViewGeometry.of(frame.camera, depth, record.masks))
        regions += [(level, int(region)) for level, region in zip(record.levels, record.region_ids)]
    return views, regions


def test_masks_of_one_region_match_across_views_and_nested_masks_do_not(small_run):
    views, regions = ground_truth_views(RunStore(small_run))
    edges = scored_matches(views)[0]
    assert len(edges) > 0 and (edges[:, 0] < edges[:, 1]).all()
    same = np.array([regions[a] == regions[b] for a, b in edges])
    assert same.mean() >= 0.9  # a part never matches the object around it, only the same part elsewhere
    offsets = np.cumsum([0] + [view.count for view in views])
    view_of = np.searchsorted(offsets, edges, side="right") - 1
    assert (view_of[:, 0] != view_of[:, 1]).all()  # never two masks of one view


def test_mask_bits_hold_each_pixels_masks():
    generator = np.random.default_rng(0)
    masks = generator.random((11, 7, 5)) < 0.4  # 11 masks: two bytes a pixel, the second one part used
    view = ViewGeometry.of(_camera(), torch.ones(7, 5), masks)
    assert view.mask_bits.shape == (35, 2) and view.count == 11
    pixels = torch.tensor([0, 3, 17, 34])
    np.testing.assert_array_equal(view.membership(pixels).numpy(), masks.reshape(11, -1)[:, pixels.numpy()])
    empty = ViewGeometry.of(_camera(), torch.ones(7, 5), np.zeros((0, 7, 5), dtype=bool))
    assert empty.count == 0 and empty.membership(pixels).shape == (0, 4)


def test_nearest_view_matching_compares_each_view_with_its_nearest_only(small_run):
    views, _ = ground_truth_views(RunStore(small_run))
    overlaps = view_overlaps(views)
    assert overlaps.shape == (5, 5) and (overlaps.diagonal() == 0).all() and ((overlaps >= 0) & (overlaps <= 1)).all()
    mutual = torch.minimum(overlaps, overlaps.T)
    pairs = nearest_pairs(views, 1)
    assert len(pairs) <= len(views) and all(u < v for u, v in pairs)
    for u in range(len(views)):  # each view is paired with the view of its largest mutual overlap
        best = int(mutual[u].argmax())
        assert (min(u, best), max(u, best)) in pairs
    # a pair's matches do not depend on the other pairs: nearest-view matching keeps exactly the all-pairs
    # matches between the views it pairs
    offsets = np.cumsum([0] + [view.count for view in views])
    every = scored_matches(views, neighbours=0)[0]
    view_of = lambda edges: [tuple(pair) for pair in np.searchsorted(offsets, edges, side="right") - 1]  # noqa: E731
    expected = every[[pair in pairs for pair in view_of(every)]]
    nearest = scored_matches(views, neighbours=1)[0]
    np.testing.assert_array_equal(nearest, expected)
    assert 0 < len(nearest) < len(every)
    np.testing.assert_array_equal(scored_matches(views, neighbours=4)[0], every)  # V - 1 neighbours: every pair


def test_tracks_chain_matches_strongest_first_with_one_mask_per_view():
    view_of = np.array([0, 1, 2, 1, 3])  # mask 3 is a second mask of view 1 (say the object around part 1)
    edges = np.array([[0, 1], [1, 2], [0, 3], [2, 4]])
    labels = tracks(edges, np.array([0.9, 0.8, 0.7, 0.6]), view_of)
    assert labels[0] == labels[1] == labels[2] == labels[4] and labels[3] != labels[0]  # 0-3 would repeat view 1
    stronger = tracks(edges, np.array([0.6, 0.8, 0.9, 0.7]), view_of)  # now 0-3 comes first, and 0-1 is refused
    assert stronger[0] == stronger[3] and stronger[1] == stronger[2] == stronger[4] and stronger[0] != stronger[1]
    assert list(tracks(np.zeros((0, 2), dtype=np.int64), np.zeros(0), view_of)) == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("average", ["mean", "median"])
def test_a_tracks_average_is_the_consensus_over_its_pairs(average):
    generator = torch.Generator().manual_seed(3)
    targets = torch.randn(9, 5, generator=generator, dtype=torch.float64) * 4
    labels = np.array([0, 1, 0, 2, 1, 0, 3, 1, 0])
    weights = torch.rand(9, generator=generator, dtype=torch.float64) + 0.5
    for w in (None, weights):
        torch.testing.assert_close(track_targets(targets, labels, average, w),
                                   consensus_targets(targets, track_edges(labels), average, w))
    merged = track_targets(targets, labels)
    torch.testing.assert_close(merged.norm(dim=-1), targets.norm(dim=-1))  # norms kept
    torch.testing.assert_close(merged[6], targets[6])  # a track of one: unchanged


def test_tracks_gather_a_regions_masks_across_views_that_were_not_compared(small_run):
    views, regions = ground_truth_views(RunStore(small_run))
    edges, scores = scored_matches(views, neighbours=1)
    assert len(scores) == len(edges) and (scores >= 0.5).all() and (scores <= 1).all()
    view_of = np.repeat(np.arange(len(views)), [view.count for view in views])
    labels = tracks(edges, scores, view_of)
    for label in np.unique(labels):
        members = np.flatnonzero(labels == label)
        assert len(set(view_of[members])) == len(members)  # one mask per view
    chained = track_edges(labels)
    assert len(chained) > len(edges)  # pairs of views never compared joined through a third
    same = np.array([regions[a] == regions[b] for a, b in chained])
    assert same.mean() >= 0.9


def test_a_view_that_does_not_see_a_region_matches_nothing(tiny_run):
    views, _ = ground_truth_views(RunStore(tiny_run))
    far = views[1]
    behind = ViewGeometry(far.camera, torch.where(far.depth > 0, far.depth * 3.0, far.depth), far.mask_bits, far.count)
    edges, _ = scored_matches([views[0], behind])  # every surface of the second view lies far behind the first's
    assert len(edges) == 0
    overlaps = view_overlaps([views[0], behind])
    assert float(overlaps[1, 0]) == 0.0 and float(overlaps[0, 1]) < 0.05  # its points lie where the first sees none
    assert nearest_pairs([views[0], behind, views[0]], 1) == [(0, 2)]  # never paired with a view it does not see


def test_depth_tolerance_and_overlap_are_what_decide():
    # two views of one flat wall at z = 2 from the same pose: the same pixel is the same point
    camera = _camera()
    depth = torch.full((camera.height, camera.width), 2.0)
    left = torch.zeros(camera.height, camera.width, dtype=torch.bool)
    left[:, :10] = True
    shifted = torch.zeros_like(left)
    shifted[:, 4:14] = True  # 6 of its 10 columns are the first mask's
    first = ViewGeometry.of(camera, depth, left[None])
    assert len(scored_matches([first, ViewGeometry.of(camera, depth, shifted[None])], min_overlap=0.5)[0]) == 1
    assert len(scored_matches([first, ViewGeometry.of(camera, depth, shifted[None])], min_overlap=0.7)[0]) == 0
    nearer = ViewGeometry.of(camera, depth * 0.9, left[None])  # 10% off: not the same surface at 5%
    assert len(scored_matches([first, nearer], depth_tolerance=0.05)[0]) == 0
    assert len(scored_matches([first, nearer], depth_tolerance=0.15)[0]) == 1


def _camera():
    from representations.base import Camera

    return Camera(20.0, 20.0, 10.0, 8.0, 20, 16, torch.eye(4))


def test_consensus_averages_directions_keeps_norms_and_leaves_unmatched_targets():
    targets = torch.tensor([[11.0, 0.0], [0.0, 11.0], [5.0, 0.0], [0.0, 0.0], [-3.0, 0.0]])
    edges = np.array([[0, 1], [3, 4]])
    result = consensus_targets(targets, edges)
    expected = float(11.0 / np.sqrt(2.0))
    torch.testing.assert_close(result[0], torch.tensor([expected, expected]))
    torch.testing.assert_close(result[1], torch.tensor([expected, expected]))
    torch.testing.assert_close(result[2], targets[2])  # no match: unchanged
    assert torch.isfinite(result).all() and float(result[3].norm()) == 0.0  # a zero target stays zero
    torch.testing.assert_close(result[4], targets[4])  # its only match is the zero vector


def test_weights_make_a_view_count_in_proportion_in_both_averages():
    targets = torch.tensor([[1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    edges = np.array([[0, 1]])
    weighted = consensus_targets(targets, edges, weights=torch.tensor([3.0, 1.0]))
    torch.testing.assert_close(weighted[0], torch.nn.functional.normalize(torch.tensor([3.0, 1.0]).double(), dim=0))
    torch.testing.assert_close(weighted[0], weighted[1])
    uniform = consensus_targets(targets, edges, weights=torch.ones(2))
    torch.testing.assert_close(uniform, consensus_targets(targets, edges))
    heavy = consensus_targets(targets, edges, "median", weights=torch.tensor([100.0, 1.0]))
    assert float(heavy[0] @ targets[0]) > 0.95  # the geometric median follows the heavy view


def test_opposite_targets_that_cancel_keep_their_own_direction():
    targets = torch.tensor([[2.0, 0.0], [-2.0, 0.0]], dtype=torch.float64)
    result = consensus_targets(targets, np.array([[0, 1]]))
    torch.testing.assert_close(result, targets)


@pytest.mark.parametrize("edges", [np.zeros((0, 2), dtype=np.int64)])
def test_no_matches_change_nothing(edges):
    targets = torch.randn(4, 3)
    torch.testing.assert_close(consensus_targets(targets, edges), targets)


def test_the_median_consensus_ignores_a_minority_that_points_elsewhere():
    generator = torch.Generator().manual_seed(0)
    truth = torch.nn.functional.normalize(torch.randn(16, generator=generator, dtype=torch.float64), dim=0)
    clean = torch.nn.functional.normalize(truth + 0.05 * torch.randn(12, 16, generator=generator,
                                                                     dtype=torch.float64), dim=-1)
    noisy = torch.nn.functional.normalize(torch.randn(5, 16, generator=generator, dtype=torch.float64), dim=-1)
    targets = 11.0 * torch.cat([clean, noisy])
    edges = np.array([(0, k) for k in range(1, len(targets))])  # target 0 matches every other view
    mean, median = (consensus_targets(targets, edges, average)[0] for average in ("mean", "median"))
    angle = lambda a: float(torch.acos((torch.nn.functional.normalize(a, dim=0) @ truth).clamp(-1, 1)))  # noqa: E731
    assert angle(median) < 0.5 * angle(mean)
    assert float(median.norm()) == pytest.approx(11.0)


def test_the_median_of_identical_targets_is_that_target():
    targets = torch.tensor([[3.0, 4.0], [3.0, 4.0], [6.0, 8.0]], dtype=torch.float64)
    result = consensus_targets(targets, np.array([[0, 1], [1, 2]]), "median")
    torch.testing.assert_close(result, targets)  # coincident directions: finite, unchanged


@pytest.fixture(scope="module")
def dense_run(tmp_path_factory):
    """`small_run`'s views over a scene of 12,000 surface points (at 1,500 the initial splat covers too little
    of the views to match by)."""
    root = tmp_path_factory.mktemp("dense")
    assert main(["synth", str(root / "scene"), "--train-views", "5", "--test-views", "1", "--width", "96",
                 "--height", "72", "--set", "synth.surface_points=12000", "--quiet"]) == 0
    assert main(["preprocess", str(root / "scene"), str(root / "run"), "--quiet"]) == 0
    return root / "run"


def test_the_untrained_splat_of_the_scenes_points_matches_a_regions_masks_across_views(dense_run):
    from openhype.core.config import Config
    from openhype.stages.supervision import initial_tracks

    store, config = RunStore(dense_run), Config()
    mask_data = store.mask_data(splits=("train",))
    labels = initial_tracks(store.scene(), mask_data, config.field.of("splat"), config.train)
    views, regions = ground_truth_views(store)
    edges, scores = scored_matches(views)
    truth = tracks(edges, scores, np.repeat(np.arange(len(views)), [view.count for view in views]))
    tracked, truth_tracked = (np.bincount(labels)[labels] > 1).mean(), (np.bincount(truth)[truth] > 1).mean()
    pairs = [(a, b) for a in range(len(labels)) for b in range(a + 1, len(labels)) if labels[a] == labels[b]]
    print(f"tracked {tracked:.2f} (ground-truth depth {truth_tracked:.2f}), "
          f"{np.mean([regions[a] == regions[b] for a, b in pairs]):.3f} of {len(pairs)} pairs one region")
    # five views of an untrained splat (at 0.1 opacity, depth on 60% of the pixels): half the masks the true
    # depth tracks, and (the point) no wrong merges; at the demo's 48 views 92% of the masks, 3% wrong pairs
    assert tracked >= 0.5 * truth_tracked
    assert np.mean([regions[a] == regions[b] for a, b in pairs]) >= 0.9
    view_of = np.repeat(np.arange(len(mask_data.train)), [len(record) for record in mask_data.train])
    assert all(view_of[a] != view_of[b] for a, b in pairs)
