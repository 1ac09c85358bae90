"""`openhype segment`: the tree nests and partitions the Gaussians, the metric scores a known tree exactly,
the cuts come from the train masks, and the verb writes tree.json, a 3DGS PLY with segment properties and a
picture; bad input exits 2."""

import json

import numpy as np
import pytest
import torch
from plyfile import PlyData

from openhype.cli import main
from openhype.core.errors import InputError
from openhype.outputs.segments import (
    SegmentLevels,
    label_nodes,
    level_cuts,
    level_span,
    naming_metric,
    parts_per_parent,
    segment_by_features,
    segment_metric,
    segment_tree,
    split_segments,
    tree_nodes,
)


def _blobs(rng, centres, count, spread):
    return np.concatenate([centre + spread * rng.normal(size=(count, len(centre))) for centre in centres])


def test_well_separated_directions_give_nested_objects_and_parts():
    rng = np.random.default_rng(0)
    # two objects (far apart directions), each with two parts (nearby directions)
    axes = np.eye(8)
    centres = [axes[0] * 10, (axes[0] + 0.3 * axes[2]) * 10, axes[1] * 10, (axes[1] + 0.3 * axes[3]) * 10]
    features = torch.from_numpy(_blobs(rng, centres, 50, 0.05))
    levels = segment_by_features(features, torch.ones(len(features)), [0.3, 0.02], opaque=0.1)
    objects, parts = levels.segments
    assert len(np.unique(objects)) == 2 and len(np.unique(parts)) == 4
    for part in np.unique(parts):  # every part lies inside one object
        assert len(np.unique(objects[parts == part])) == 1
    truth_parts = np.repeat(np.arange(1, 5), 50)
    truth_objects = np.repeat([1, 1, 2, 2], 50)
    metric = segment_metric(levels, truth_objects, truth_parts, {1: 1, 2: 1, 3: 2, 4: 2})
    assert metric["objects"] == {"count": 2, "miou": 100.0, "recall_at_0.5": 100.0}
    assert metric["parts"]["recall_at_0.5"] == 100.0 and metric["parts_under_their_object"] == 100.0


def test_the_dendrogram_cut_by_count_gives_that_many_segments_and_the_same_tree():
    rng = np.random.default_rng(0)
    axes = np.eye(8)
    centres = [axes[0] * 10, (axes[0] + 0.3 * axes[2]) * 10, axes[1] * 10, (axes[1] + 0.3 * axes[3]) * 10]
    features = torch.from_numpy(_blobs(rng, centres, 50, 0.05))
    opacity = torch.ones(len(features))
    by_count = segment_by_features(features, opacity, None, opaque=0.1, counts=[2, 4])
    by_cut = segment_by_features(features, opacity, [0.3, 0.02], opaque=0.1)
    assert by_count.counts == [2, 4] and by_count.cuts == [None, None]
    for counted, cut in zip(by_count.segments, by_cut.segments):
        assert np.array_equal(counted, cut)  # the same dendrogram, cut at another rule
    both = segment_by_features(features, opacity, [0.3], opaque=0.1, counts=[4])  # the cuts' levels come first
    assert both.cuts == [0.3, None] and np.array_equal(both.segments[0], by_cut.segments[0]) \
        and np.array_equal(both.segments[1], by_count.segments[1])
    with pytest.raises(ValueError, match="cuts, counts or both"):
        segment_by_features(features, opacity, None, opaque=0.1)


def test_parts_that_differ_where_the_spread_is_small_are_split_by_the_whitened_k_means_not_by_the_cut():
    rng = np.random.default_rng(0)
    axes = np.eye(8)
    rows, objects, parts = [], [], []
    for whole, (axis, side) in enumerate([(0, 2), (1, 3)], start=1):
        for sign, part in ((-1, 2 * whole - 1), (1, 2 * whole)):
            # the parts differ by 0.02 along `side`; every Gaussian also strays along axis 5 (std 0.15)
            count = 120
            points = axes[axis] + sign * 0.02 * axes[side] + 0.002 * rng.normal(size=(count, 8))
            points += rng.normal(size=(count, 1)) * 0.15 * axes[5]
            rows.append(10 * points)
            objects += [whole] * count
            parts += [part] * count
    features = torch.from_numpy(np.concatenate(rows))
    truth_objects, truth_parts = np.array(objects), np.array(parts)
    opacity = torch.ones(len(features))
    object_of_part = {1: 1, 2: 1, 3: 2, 4: 2}
    tree = segment_tree(features, opacity, object_cut=0.3, parts=2, opaque=0.1)
    metric = segment_metric(tree, truth_objects, truth_parts, object_of_part)
    assert tree.counts == [2, 4] and tree.cuts == [0.3, None]
    assert metric["objects"]["recall_at_0.5"] == 100.0 and metric["parts"]["recall_at_0.5"] == 100.0
    assert metric["parts_under_their_object"] == 100.0
    # cosine distances see the stray direction first: the dendrogram's cuts into 4 do not find the parts
    cut = segment_by_features(features, opacity, None, opaque=0.1, counts=[2, 4])
    assert segment_metric(cut, truth_objects, truth_parts, object_of_part)["parts"]["recall_at_0.5"] < 50.0


def test_a_segment_larger_than_the_k_means_sample_is_fitted_on_a_sample_and_every_gaussian_joins_a_part(monkeypatch):
    rng = np.random.default_rng(0)
    halves = [np.array([1.0, 0.1, 0]), np.array([1.0, -0.1, 0])]
    features = torch.from_numpy(np.concatenate([half + 0.01 * rng.normal(size=(500, 3)) for half in halves]))
    monkeypatch.setattr("openhype.outputs.segments.KMEANS_SAMPLE", 100)
    split = split_segments(features, np.zeros(1000, dtype=np.int64), parts=2)
    assert split[:500].tolist() == [0] * 500 and split[500:].tolist() == [1] * 500


def test_a_segment_no_larger_than_its_parts_stays_whole_and_coincident_gaussians_stay_one_part():
    features = torch.tensor([[1.0, 0, 0]] * 5 + [[0, 1.0, 0]] * 2, dtype=torch.float64)
    segments = np.array([0, 0, 0, 0, 0, 1, 1])
    split = split_segments(features, segments, parts=2)
    assert split.tolist() == [0, 0, 0, 0, 0, 1, 1]  # five coincident points: one part; two points: kept whole
    segments[0] = -1
    assert split_segments(features, segments, parts=3)[0] == -1


def test_the_parts_per_segment_are_the_median_children_of_a_train_mask_with_children():
    # image 0: mask 0 has children 1, 2, 3; image 1: mask 0 has children 1, 2 and mask 3 child 4
    parents = [[[], [0], [0], [0]], [[], [0], [0], [], [3]]]
    assert parts_per_parent(parents) == 2
    assert parts_per_parent([[[], [0], [0], [0]]]) == 3
    assert parts_per_parent([[[], [0]]]) == 2  # a lone child still splits its parent in two
    with pytest.raises(InputError, match="no parent-child"):
        parts_per_parent([[[], []]])


def test_each_level_is_named_on_its_own_span_of_the_geodesic_and_the_names_are_scored():
    assert [level_span(level, 2, 20) for level in (0, 1)] == [(11, 20), (1, 10)]  # objects coarse, parts fine
    assert level_span(0, 1, 20) == (1, 20) and level_span(0, 3, 20) == (14, 20) and level_span(2, 3, 20) == (1, 7)
    assert level_span(0, 2, 1) == level_span(1, 2, 1) == (1, 1)  # one step: every level uses it
    levels = SegmentLevels([np.array([0, 0, 0, 0, -1]), np.array([0, 0, 1, 1, -1])],
                           np.array([True] * 4 + [False]), [None, None])
    nodes = tree_nodes(levels)
    phrases = ["chair", "seat", "legs"]
    coarse = torch.tensor([[0.9] * 5, [0.5] * 5, [0.4] * 5])  # the coarse span: the object's name wins
    fine = torch.tensor([[0.6] * 5, [0.9, 0.9, 0.1, 0.1, 0], [0.1, 0.1, 0.8, 0.8, 0]])
    label_nodes(nodes, {0: coarse, 1: fine}, phrases, top=2)
    assert [node["labels"][0][0] for node in nodes] == ["chair", "seat", "legs"]
    assert nodes[1]["labels"][1] == ["chair", pytest.approx(0.6)]
    objects, parts = np.array([1, 1, 1, 1, 0]), np.array([1, 1, 2, 2, 0])
    shares = naming_metric(levels, nodes, [objects, parts], [{1: "chair"}, {1: "seat", 2: "back"}])
    assert shares == [100.0, 50.0]  # part 2 ("back") is matched by the segment named "legs"


def test_uncounted_gaussians_are_in_no_segment_and_the_nodes_partition_the_rest():
    rng = np.random.default_rng(1)
    features = torch.from_numpy(rng.normal(size=(40, 6)))
    features[:5] = 0.0  # never lifted
    opacity = torch.full((40,), 0.5)
    opacity[5:8] = 0.01  # transparent
    levels = segment_by_features(features, opacity, [0.5, 0.1], opaque=0.1)
    assert (np.stack(levels.segments)[:, :8] == -1).all() and levels.counted.sum() == 32
    nodes = tree_nodes(levels)
    for level in (0, 1):
        members = sorted(g for n in nodes if n["level"] == level for g in n["gaussians"])
        assert members == list(range(8, 40))
    by_id = {n["id"]: n for n in nodes}
    for node in nodes:
        if node["level"] == 1:
            assert set(node["gaussians"]) <= set(by_id[node["parent"]]["gaussians"])
        else:
            assert node["parent"] is None
    with pytest.raises(InputError, match="lifted"):
        segment_by_features(torch.zeros(3, 4), torch.ones(3), [0.5, 0.1], opaque=0.1)


def test_a_part_split_across_objects_is_not_under_its_object():
    objects = np.array([0, 0, 1, 1])
    parts = np.array([0, 1, 2, 3])
    levels = SegmentLevels([objects, parts], np.ones(4, bool), [None, None])
    truth_objects = np.array([1, 1, 2, 2])
    truth_parts = np.array([5, 6, 6, 7])  # part 6 of object 1 straddles both object segments
    metric = segment_metric(levels, truth_objects, truth_parts, {5: 1, 6: 1, 7: 2})
    assert metric["objects"]["recall_at_0.5"] == 100.0
    assert metric["parts_under_their_object"] == pytest.approx(100 * 2 / 3)


def test_the_cuts_are_the_median_sibling_and_parent_distances_of_the_train_masks():
    targets = np.array([[1.0, 0, 0], [1.0, 0.1, 0], [1.0, -0.1, 0], [0, 1.0, 0]])
    parents = [[[], [0], [0], []]]  # masks 1 and 2 are children of mask 0; mask 3 stands alone
    sibling, parent = level_cuts(targets, parents, np.array([0, 4]))
    unit = targets / np.linalg.norm(targets, axis=1, keepdims=True)
    assert sibling == pytest.approx(1 - unit[1] @ unit[2])
    assert parent == pytest.approx(1 - unit[1] @ unit[0])
    with pytest.raises(InputError, match="no parent-child"):
        level_cuts(targets, [[[], [], [], []]], np.array([0, 4]))


def test_segment_writes_the_tree_the_ply_and_the_picture(run_copy, tmp_path, capsys):
    out = tmp_path / "segments"
    assert main(["segment", str(run_copy), "--field", "splat", "--out", str(out), "--phrases", "a chair"]) == 0
    printed = capsys.readouterr().out
    assert "level-0" in printed and "parts per segment" in printed and "geometry-only baseline" in printed
    tree = json.loads((out / "tree.json").read_text())
    vertices = PlyData.read(str(out / "segments.ply"))["vertex"].data
    assert len(vertices) == tree["gaussians"]
    for level in (0, 1):
        column = np.asarray(vertices[f"segment_{level}"])
        assert column.dtype == np.int32
        for node in (n for n in tree["nodes"] if n["level"] == level):
            assert (column[node["gaussians"]] == node["segment"]).all()
    assert all(node["labels"] and len(node["labels"][0]) == 2 for node in tree["nodes"])
    steps = tree["label_steps"]
    assert steps["level_1"][0] == 1 and steps["level_0"][0] == steps["level_1"][1] + 1  # fine span, then coarse
    assert set(tree["metric"]["named"]) == {"objects", "parts"} and "named by their own label" in printed
    assert "a chair" in tree["phrases"] and tree["metric"]["objects"]["count"] > 0
    assert tree["parts"]["per_segment"] >= 2 and tree["segments"][1] >= tree["segments"][0]
    # the picture: the render and both levels' panels, and the tree's legend in its segments' colours
    from PIL import Image

    from openhype.outputs.pictures import segment_colours

    picture = np.asarray(Image.open(out / "segments.png").convert("RGB"))
    assert picture.shape == (420, 1400, 3)
    present = {tuple(pixel) for pixel in picture.reshape(-1, 3)}
    largest = sorted((n for n in tree["nodes"] if n["level"] == 0), key=lambda n: -len(n["gaussians"]))[:3]
    for node in largest:
        colour = tuple(np.round(segment_colours(np.array([node["segment"]]))[0] * 255).astype(np.uint8))
        assert colour in present, (node["segment"], colour)


@pytest.mark.parametrize("extra, expected", [(["--field", "nerf"], "no Gaussians"),
                                             (["--out", "{file}/segments"], "is a file, not a folder")])
def test_bad_segment_requests_exit_2(run_copy, tmp_path, capsys, extra, expected):
    (tmp_path / "file").write_text("")
    extra = [arg.format(file=tmp_path / "file") for arg in extra]
    assert main(["segment", str(run_copy), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err, err
    assert not (run_copy / "segments").exists()


def test_a_written_tree_reads_back_and_a_damaged_or_stale_one_does_not(tmp_path):
    from openhype.outputs.segment_run import load_segments

    assert load_segments(tmp_path, 5) is None  # no tree yet
    tree = {"gaussians": 5, "nodes": [{"id": 0, "parent": None, "level": 0, "segment": 0, "gaussians": [0, 1, 2]},
                                      {"id": 1, "parent": 0, "level": 1, "segment": 0, "gaussians": [0, 1]}]}
    (tmp_path / "tree.json").write_text(json.dumps(tree))
    loaded = load_segments(tmp_path, 5)
    assert loaded.levels[0].tolist() == [0, 0, 0, -1, -1] and loaded.levels[1].tolist() == [0, 0, -1, -1, -1]
    assert load_segments(tmp_path, 6) is None  # made for another field: stale, not used
    (tmp_path / "tree.json").write_text(json.dumps({**tree, "made_from": {"field": "abc"}}))
    assert load_segments(tmp_path, 5, "abc") is not None and load_segments(tmp_path, 5, "other") is None
    (tmp_path / "tree.json").write_text('{"gaussians": 5, "nodes": [{"level": 0}]')
    with pytest.raises(InputError, match="tree.json"):
        load_segments(tmp_path, 5)
    tree["nodes"][0]["gaussians"] = [0, 9]
    (tmp_path / "tree.json").write_text(json.dumps(tree))
    with pytest.raises(InputError, match="outside 0..4"):
        load_segments(tmp_path, 5)


@pytest.mark.slow
def test_the_segments_of_a_trained_run_find_its_objects_and_parts(trained_run_copy):
    # measured on the trained run (AMD EPYC; 2 threads, 1 thread): objects mIoU 54.1, 56.5; parts 38.9, 38.1; parts
    # under their object's segment 84.2%, 94.7%; the geometry-only baseline 23.1, 22.0 / 24.8, 24.2 / 52.6%, 47.4%
    assert main(["segment", str(trained_run_copy)]) == 0
    tree = json.loads((trained_run_copy / "segments" / "tree.json").read_text())
    metric, baseline = tree["metric"], tree["geometry_baseline"]
    assert metric["objects"]["miou"] >= 40.0 and metric["parts"]["miou"] >= 30.0, metric
    assert metric["objects"]["miou"] >= baseline["objects"]["miou"] + 15.0, (metric, baseline)
    assert metric["parts_under_their_object"] >= 70.0, metric


def test_the_sample_grows_until_every_small_region_has_its_own_sampled_gaussians(monkeypatch):
    from scipy.spatial import cKDTree

    import openhype.outputs.segments as segments

    monkeypatch.setattr(segments, "SAMPLE", 100)
    monkeypatch.setattr(segments, "COVER_DRAW", 10)
    rng = np.random.default_rng(3)
    centres = rng.normal(size=(30, 8)) * 10  # 30 small regions of 3 points, far apart, beside 20,000 in one blob
    points = np.concatenate([rng.normal(size=(20000, 8)) * 0.01, np.repeat(centres, 3, axis=0)
                             + rng.normal(size=(90, 8)) * 0.01])
    drawn, _ = segments.covering_sample(points, None, 0)
    assert len(drawn) == 100
    radius = 0.5
    assert (cKDTree(points[drawn]).query(points[20000:])[0] > radius).sum() > 60  # the draw alone misses most
    sample, nearest = segments.covering_sample(points, radius, 0)
    assert len(sample) <= segments.SAMPLE_MAX and len(set(sample.tolist())) == len(sample)
    assert (np.linalg.norm(points - points[sample][nearest], axis=1) <= radius).all()
    regions = {int(i - 20000) // 3 for i in sample if i >= 20000}
    assert regions == set(range(30))
