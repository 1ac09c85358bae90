"""Walk fidelity: the shares of a hand-made set of walks, the sampling of labelled pixels, and `eval` on the
tiny run (field and 2D baseline) and on the trained run's Gaussians, whose walks are the ones `query --pixel`
prints: counted again with this file's own draw (`_draw`) and ground truth (`_surface_ids`), never the
product's `sample_points` and `gaussian_truth`, so a bug in either fails here."""

import json

import numpy as np
import pytest
import torch

from openhype.cli import main
from openhype.core.config_loader import load_config
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation3d import CUT_SHARE, OPAQUE, STRIDE
from openhype.outputs.walk_fidelity import (
    PER_REGION,
    SEED,
    best_labels,
    sample_points,
    summarise_walks,
)
from openhype.outputs.walks import scene_phrases, walk
from openhype.query.engine import engine_for
from openhype.stages.lifting import gaussian_features, seen

PART, OBJECT, OTHER, OTHER_PART = 0, 1, 2, 3


def _draw(objects: np.ndarray, parts: np.ndarray, per_region: int, rng: np.random.Generator) -> list[int]:
    """The draw of the module's docstring, by another route than `sample_points`: each point on an object put
    in its region in one pass (its part, else its object's rest), then up to `per_region` of each region,
    parts before objects, in id order. `objects`, `parts`: (N,) ids, 0 = none."""
    regions: dict[tuple[int, int], list[int]] = {}
    for index, (entry, part) in enumerate(zip(objects.tolist(), parts.tolist())):
        if entry > 0:
            regions.setdefault((0, part) if part > 0 else (1, entry), []).append(index)
    return [int(index) for region in sorted(regions) for index in rng.permutation(regions[region])[:per_region]]


def _branch(info, entry: int, part: int) -> list[str]:
    """The labels of a point's branch: its object's, and its part's if it lies on one."""
    return [info.object(int(entry)).label] + ([info.part(int(part)).label] if part > 0 else [])


def _surface_ids(scene, means: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(object ids, part ids) (N,) of Gaussians at `means` (N, 3) by the 3D metric's rule, by another route than
    `gaussian_truth`: every STRIDE-th pixel of every view that has a depth lifted through K^-1 and the pose, and
    each Gaussian given the ids of the nearest of them by exhaustive search, -1 beyond the cut."""
    points, ids = [], []
    for frame in scene.frames:
        camera, depth = frame.camera, scene.synthetic.load_depth(frame)
        object_ids, part_ids = scene.synthetic.load_ids(frame)
        rows, cols = np.mgrid[0:camera.height:STRIDE, 0:camera.width:STRIDE].reshape(2, -1)
        keep = np.isfinite(depth[rows, cols])
        rows, cols = rows[keep], cols[keep]
        intrinsics = np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])
        at_unit_depth = np.linalg.solve(intrinsics, np.stack([cols + 0.5, rows + 0.5, np.ones(len(rows))]))
        pose = camera.camera_to_world.double().numpy()
        points.append((pose[:3, :3] @ (at_unit_depth * depth[rows, cols].astype(np.float64)) + pose[:3, 3:]).T)
        ids.append(np.stack([object_ids[rows, cols], part_ids[rows, cols]], axis=1))
    points, ids = np.concatenate(points), np.concatenate(ids)
    nearest = np.concatenate([np.argmin((chunk ** 2).sum(1)[:, None] - 2 * chunk @ points.T
                                        + (points ** 2).sum(1)[None], axis=1)
                              for chunk in np.array_split(means, max(1, len(means) // 256))])
    far = np.linalg.norm(means - points[nearest], axis=1) > CUT_SHARE * scene.scene_init().scene_scale
    return np.where(far, -1, ids[nearest, 0]), np.where(far, -1, ids[nearest, 1])


def test_the_shares_of_hand_made_walks():
    best = np.array([
        [PART, PART, OBJECT, OBJECT],   # clean: part then object
        [PART, OBJECT, PART, OBJECT],   # on the branch, but back down to the part: not clean
        [OTHER, PART, OBJECT, OTHER],   # two steps off the branch, finest and coarsest wrong
        [OBJECT, OBJECT, OBJECT, OBJECT],  # a point on no part: clean when all object
    ])
    part = np.array([PART, PART, PART, -1])
    whole = np.array([OBJECT] * 4)
    shares = summarise_walks(best, part, whole)
    assert shares["points"] == 4
    assert shares["steps_on_branch"] == 100 * 14 / 16
    assert shares["clean"] == 50.0
    assert shares["finest_is_part"] == pytest.approx(100 * 2 / 3)  # over the three points on a part
    assert shares["coarsest_is_object"] == 75.0
    assert summarise_walks(np.zeros((0, 4), int), np.zeros(0, int), np.zeros(0, int))["clean"] is None
    sideways = summarise_walks(np.array([[OTHER_PART, OBJECT]]), np.array([PART]), np.array([OBJECT]))
    assert sideways["clean"] == 0.0 and sideways["finest_is_part"] == 0.0


def test_the_sampling_takes_each_region_and_counts_the_room():
    objects = np.zeros((6, 6), int)
    parts = np.zeros((6, 6), int)
    objects[:3, :] = 1  # object 1: its part 11 on row 0, the rest of it outside any part
    parts[0, :] = 11
    objects[3:, :2] = 2  # object 2 has no parts
    pixels, object_ids, part_ids, room = sample_points(objects, parts, 4, np.random.default_rng(0))
    assert room == int((objects == 0).sum())
    assert sorted(part_ids.tolist()) == [0] * 8 + [11] * 4
    assert (object_ids[part_ids == 11] == 1).all() and set(object_ids[part_ids == 0]) == {1, 2}
    assert (objects.reshape(-1)[pixels] == object_ids).all() and (parts.reshape(-1)[pixels] == part_ids).all()
    assert len(set(pixels.tolist())) == len(pixels)


def test_eval_writes_the_walks_of_the_field_and_of_the_2d_baseline(run_copy, capsys):
    for field in ("splat", "2d-baseline"):
        assert main(["eval", str(run_copy), "--field", field, "--quiet"]) == 0
        out = capsys.readouterr().out
        results = json.loads((run_copy / "eval" / field / "results.json").read_text())
        walks = results["walks"]
        assert walks["points"] > 0 and walks["background"] > 0 and walks["steps"] == 20
        for key in ("steps_on_branch", "clean", "finest_is_part", "coarsest_is_object"):
            assert 0.0 <= walks[key] <= 100.0, (field, key, walks[key])
        assert "walks of" in out and "clean" in out
    # the field's share of steps on the branch, counted again from the walks `query --pixel` prints, at the
    # pixels the docstring's draw takes (`_draw`), each scored against the view's id maps
    store = RunStore(run_copy)
    engine, field = engine_for(store, load_config().query), store.load_field("splat")
    scene = store.scene()
    info, phrases = scene.synthetic, scene_phrases(scene)
    on_branch = total = room = 0
    for view, frame in enumerate(scene.split("test")):
        object_ids, part_ids = (ids.reshape(-1) for ids in info.load_ids(frame))
        room += int((object_ids == 0).sum())
        pixels = _draw(object_ids, part_ids, PER_REGION, np.random.default_rng([SEED, view]))
        with torch.no_grad():
            tangents = field.render(frame.camera, pixels=torch.tensor(pixels, dtype=torch.long)).feature
        for pixel, tangent in zip(pixels, tangents):
            branch = _branch(info, object_ids[pixel], part_ids[pixel])
            named = [step.top[0][0] for step in walk(engine, tangent, phrases)]
            on_branch += sum(label in branch for label in named)
            total += len(named)
    splat = json.loads((run_copy / "eval" / "splat" / "results.json").read_text())["walks"]
    assert splat["background"] == room
    assert total == splat["points"] * splat["steps"]
    assert splat["steps_on_branch"] == pytest.approx(100.0 * on_branch / total)


def test_a_sampled_pixel_walks_as_query_pixel_prints_it(tiny_run):
    store = RunStore(tiny_run)
    engine = engine_for(store, load_config().query)
    field = store.load_field("splat")
    frame = store.scene().split("test")[0]
    phrases = scene_phrases(store.scene())
    pixels = torch.tensor([5, 300, 900])
    with torch.no_grad():
        tangents = field.render(frame.camera, pixels=pixels).feature
    best = best_labels(engine, tangents, phrases)
    for row, tangent in zip(best, tangents):
        assert [phrases[i] for i in row] == [step.top[0][0] for step in walk(engine, tangent, phrases)]


@pytest.mark.slow
def test_eval_3d_walks_the_gaussians_on_objects(trained_run_copy, capsys):
    # the trained run: the tiny run's Gaussians all walk alike, so a walk given to the wrong Gaussian passed there
    assert main(["eval", str(trained_run_copy), "--field", "splat", "--quiet", "--3d"]) == 0
    walks = json.loads((trained_run_copy / "eval" / "splat" / "results.json").read_text())["3d"]["walks"]
    assert walks["points"] > 0 and walks["background"] > 0
    assert "Gaussians on objects" in capsys.readouterr().out
    # counted again: the opaque, lifted Gaussians, each given the ids of its nearest labelled surface point
    # (`_surface_ids`), those on objects drawn as the docstring says (`_draw`), each walked as `query --pixel`
    # walks a point
    store = RunStore(trained_run_copy)
    config = load_config()
    engine, field, scene = engine_for(store, config.query), store.load_field("splat"), store.scene()
    features = gaussian_features(field, config.query.gaussian_features, "test")
    gaussians = field.to_gaussians(features)
    object_ids, part_ids = _surface_ids(scene, gaussians.means.double().numpy())
    counted = (torch.sigmoid(gaussians.opacity_logits) > OPAQUE).numpy() & seen(features).numpy()
    assert walks["background"] == int((counted & (object_ids <= 0)).sum())
    on_object = counted & (object_ids > 0)
    objects, parts = np.where(on_object, object_ids, 0), np.where(on_object, part_ids, 0)
    chosen = _draw(objects, parts, PER_REGION * len(scene.split("test")), np.random.default_rng(SEED))
    phrases = scene_phrases(scene)
    on_branch = total = 0
    for index in chosen:
        branch = _branch(scene.synthetic, objects[index], parts[index])
        named = [step.top[0][0] for step in walk(engine, features[index], phrases)]
        on_branch += sum(label in branch for label in named)
        total += len(named)
    assert walks["points"] == len(chosen) and walks["steps"] * len(chosen) == total
    assert walks["steps_on_branch"] == pytest.approx(100.0 * on_branch / total)


@pytest.mark.slow
def test_the_walks_of_a_trained_run_stay_on_their_branch(trained_run_copy):
    # measured on the trained run (AMD EPYC; 2 threads, 1 thread): 39.1%, 39.8% of the steps on the branch, step 20
    # names the object 31.2%, 31.6%; a walk naming labels at random stays on its branch 2 steps of 27 (7.4%)
    assert main(["eval", str(trained_run_copy), "--field", "splat", "--quiet"]) == 0
    walks = json.loads((trained_run_copy / "eval" / "splat" / "results.json").read_text())["walks"]
    assert walks["phrases"] == 27
    assert walks["steps_on_branch"] >= 30.0 and walks["coarsest_is_object"] >= 20.0, walks
