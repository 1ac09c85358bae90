"""Walk fidelity: the shares of a hand-made set of walks, the sampling of labelled pixels, and `eval` on the
tiny run (field and 2D baseline), whose walks are the ones `query --pixel` prints."""

import json

import numpy as np
import pytest
import torch

from openhype.cli import main
from openhype.core.config_loader import load_config
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation3d import OPAQUE, gaussian_truth
from openhype.outputs.walk_fidelity import (
    PER_REGION,
    SEED,
    best_labels,
    labelled_pixels,
    sample_points,
    summarise_walks,
)
from openhype.outputs.walks import scene_phrases, walk
from openhype.query.engine import engine_for
from openhype.stages.lifting import gaussian_features, seen

PART, OBJECT, OTHER, OTHER_PART = 0, 1, 2, 3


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
    # the field's share of steps on the branch, counted again from the walks `query --pixel` prints
    store = RunStore(run_copy)
    engine, field = engine_for(store, load_config().query), store.load_field("splat")
    scene = store.scene()
    phrases = scene_phrases(scene)
    on_branch = total = 0
    for frame, pixels, parts, objects, _ in labelled_pixels(scene, phrases):
        with torch.no_grad():
            tangents = field.render(frame.camera, pixels=torch.from_numpy(pixels)).feature
        for tangent, part, whole in zip(tangents, parts, objects):
            named = [phrases.index(step.top[0][0]) for step in walk(engine, tangent, phrases)]
            on_branch += sum(index in (part, whole) for index in named)
            total += len(named)
    splat = json.loads((run_copy / "eval" / "splat" / "results.json").read_text())["walks"]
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
    # counted again: the opaque, lifted Gaussians on objects, drawn as the metric draws them, each walked as
    # `query --pixel` walks a point
    store = RunStore(trained_run_copy)
    config = load_config()
    engine, field, scene = engine_for(store, config.query), store.load_field("splat"), store.scene()
    features = gaussian_features(field, config.query.gaussian_features, "test")
    gaussians = field.to_gaussians(features)
    object_ids, part_ids, _ = gaussian_truth(scene, gaussians)
    counted = (torch.sigmoid(gaussians.opacity_logits) > OPAQUE).numpy() & seen(features).numpy()
    assert walks["background"] == int((counted & (object_ids <= 0)).sum())
    objects = np.where(counted, object_ids, 0)
    parts = np.where(counted & (object_ids > 0), np.maximum(part_ids, 0), 0)
    draw = PER_REGION * len(scene.split("test"))
    chosen, _, _, _ = sample_points(np.maximum(objects, 0), parts, draw, np.random.default_rng(SEED))
    phrases = scene_phrases(scene)
    info = scene.synthetic
    on_branch = total = 0
    for index in chosen:
        named = [step.top[0][0] for step in walk(engine, features[index], phrases)]
        branch = [info.object(int(objects[index])).label]
        branch += [info.part(int(parts[index])).label] if parts[index] else []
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
