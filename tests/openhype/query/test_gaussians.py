"""The Gaussians decoded (and cached in the run) and scored per Gaussian, no rendering; the 3D metric on a
synthetic scene."""

import numpy as np
import pytest
import torch
from plyfile import PlyData

from hyperbolic import lorentz
from openhype.cli import main
from openhype.core.config_loader import load_config
from openhype.core.errors import InputError
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation3d import evaluate_3d, gaussian_membership, gaussian_truth, ground_truth_points
from openhype.query.engine import engine_for
from openhype.query.gaussians import cached_decoded_gaussians, decode_gaussians, gaussian_relevancies, selected


@pytest.fixture(scope="module")
def trained_engine(tiny_run, tmp_path_factory):
    """The tiny run with an auto-encoder trained long enough to decode its own latents well."""
    import shutil

    run = tmp_path_factory.mktemp("gaussians") / "run"
    shutil.copytree(tiny_run, run)
    assert main(["train-ae", str(run), "--epochs", "300", "--force", "--quiet"]) == 0
    store = RunStore(run)
    return store, engine_for(store, load_config().query)


def test_hand_set_features_select_exactly_the_gaussians_of_the_prompt(trained_engine):
    store, engine = trained_engine
    model = store.autoencoder()
    prompts = ["red chair", "floor"]
    with torch.no_grad():
        texts = torch.from_numpy(np.asarray(engine.encode_text(prompts))).float()
        targets = lorentz.to_boundary(lorentz.logmap0(model.encode(texts), c=model.curvature), c=model.curvature)
    owner = torch.tensor([0] * 30 + [1] * 50)[torch.randperm(80, generator=torch.Generator().manual_seed(0))]
    features = targets[owner]  # every Gaussian carries one of the two prompts' latents
    gaussians = decode_gaussians(engine, features)
    relevancy = gaussian_relevancies(engine, gaussians, prompts)
    for index in range(len(prompts)):
        assert torch.equal(selected(relevancy[index], 0.4), owner == index)
    every_step = engine.step_relevancies(gaussians.decoded, prompts)[:, :, 0, :]  # (M, N, T), finest first
    for step in (1, 7, engine.config.steps):
        at_step = gaussian_relevancies(engine, gaussians, prompts, step=step)
        torch.testing.assert_close(at_step, every_step[..., step - 1])
    steps = engine.config.steps
    torch.testing.assert_close(gaussian_relevancies(engine, gaussians, prompts, span=(1, steps)), relevancy)
    torch.testing.assert_close(gaussian_relevancies(engine, gaussians, prompts, span=(7, 7)), every_step[..., 6])
    coarse = gaussian_relevancies(engine, gaussians, prompts, span=(steps // 2 + 1, steps))  # the config's softmax
    weights = torch.softmax(every_step[..., steps // 2:], dim=-1)
    torch.testing.assert_close(coarse, (weights * every_step[..., steps // 2:]).sum(-1))
    with pytest.raises(InputError, match="--step 0"):
        gaussian_relevancies(engine, gaussians, prompts, span=(0, 3))


def test_the_cache_is_rebuilt_when_the_field_changes(run_copy):
    store, config = RunStore(run_copy), load_config(overrides=["query.path=gaussians"])
    engine = engine_for(store, config.query)
    cached_decoded_gaussians(store, "splat", store.load_field("splat"), engine)
    assert cached_decoded_gaussians(store, "splat", store.load_field("splat"), engine).cached
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "3", "--quiet", "--force"]) == 0
    store = RunStore(run_copy)
    again = cached_decoded_gaussians(store, "splat", store.load_field("splat"), engine)
    assert not again.cached and again.count == store.load_field("splat").num_gaussians


def test_query_gaussians_writes_a_3dgs_ply_with_the_relevancy(tiny_run, tmp_path, capsys):
    out = tmp_path / "chair.ply"
    assert main(["query", str(tiny_run), "red chair", "--field", "splat", "--gaussians", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Gaussians" in printed and (" s (decoding" in printed or " s (loading" in printed)
    vertex = PlyData.read(str(out))["vertex"]
    names = [p.name for p in vertex.properties]
    count = len(RunStore(tiny_run).load_field("splat").to_gaussians())
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert "opacity" in names and "f_hyp_31" in names and names[-1] == "relevancy" and len(vertex.data) == count
    assert np.isfinite(np.asarray(vertex["relevancy"])).all()
    # --select keeps exactly the Gaussians whose step-3 relevancy, min-max normalised (x2 - 1), is above the
    # threshold; the threshold is the median of those values, so that it splits them (the tiny run's values
    # cluster near 0 and near 1, where a round threshold such as 0.5 could not tell one threshold from another)
    every, kept = tmp_path / "step3.ply", tmp_path / "kept.ply"
    assert main(["query", str(tiny_run), "red chair", "--field", "splat", "--gaussians", str(every),
                 "--step", "3"]) == 0
    step3 = np.asarray(PlyData.read(str(every))["vertex"]["relevancy"], dtype=np.float64)
    assert step3.max() > step3.min() and not np.array_equal(step3, np.asarray(vertex["relevancy"]))
    scaled = np.clip(2 * (step3 - step3.min()) / (step3.max() - step3.min()) - 1, 0, 1)
    threshold = float(np.median(scaled))
    assert main(["query", str(tiny_run), "red chair", "--field", "splat", "--gaussians", str(kept), "--select",
                 "--threshold", f"{threshold!r}", "--step", "3"]) == 0
    chosen = np.sort(step3[scaled > threshold + 1e-9])
    kept_relevancy = np.sort(np.asarray(PlyData.read(str(kept))["vertex"]["relevancy"], dtype=np.float64))
    assert 0 < len(kept_relevancy) < count
    assert abs(len(kept_relevancy) - len(chosen)) <= 2  # a value at the threshold may fall either side of it
    np.testing.assert_allclose(kept_relevancy[-len(chosen) + 2:], chosen[-len(chosen) + 2:], rtol=1e-6)


def test_bad_gaussian_queries_exit_2(tiny_run, tmp_path, capsys):
    out = tmp_path / "x.ply"
    assert main(["query", str(tiny_run), "chair", "--field", "nerf", "--gaussians", str(out)]) == 2
    assert "splat" in capsys.readouterr().err
    assert main(["query", str(tiny_run), "chair", "--field", "splat", "--gaussians", str(out), "--step", "99"]) == 2
    assert "--step" in capsys.readouterr().err
    assert main(["query", str(tiny_run), "chair", "--select"]) == 2
    assert main(["query", str(tiny_run), "chair", "--gaussians", str(tmp_path / "x.txt")]) == 2
    assert not out.exists()


def test_the_labelled_surface_puts_each_part_anchor_on_its_part(tiny_scene):
    from openhype.core.data import load_scene

    scene = load_scene(tiny_scene)
    surface = ground_truth_points(scene, stride=1)
    anchors = [(part.id, part.anchor) for part in scene.synthetic.parts if part.anchor is not None]
    means = np.array([anchor for _, anchor in anchors])
    _, part_ids = gaussian_membership(means, surface, cut=0.2)
    # an anchor is a point on its part's visible surface (synth's scene.json, found from the meshes); the
    # tiny scene's 6 views at 48x36 do not see every part, so a few anchors have no surface of theirs near
    agree = np.mean([found == part for found, (part, _) in zip(part_ids, anchors)])
    assert agree >= 0.85


def test_the_3d_metric_scores_every_prompt_of_the_scene(tiny_run):
    store = RunStore(tiny_run)
    scored = evaluate_3d(store, load_config(), "splat")
    info = store.scene().synthetic
    assert len(scored["prompts"]) == len(info.objects) + len(info.parts)
    assert scored["gaussians_on_the_surface"] > 0
    assert set(scored["summary"]) == {"overall", "object", "part"}
    # every prompt's IoU counted again: the Gaussians whose relevancy, min-max normalised (x2 - 1), is above
    # the threshold, against the ones the ground truth gives that prompt's object or part
    config = load_config()
    engine = engine_for(store, config.query)
    field = store.load_field("splat")
    features = field.lifted_features()[0]
    object_ids, part_ids, _ = gaussian_truth(store.scene(), field.to_gaussians(features))
    labels = [p["prompt"] for p in scored["prompts"]]
    relevancies = gaussian_relevancies(engine, decode_gaussians(engine, features), labels).double().numpy()
    regions = {**{(o.label, "object"): o.id for o in info.objects}, **{(q.label, "part"): q.id for q in info.parts}}
    for prompt, relevancy in zip(scored["prompts"], relevancies):
        scaled = np.clip(2 * (relevancy - relevancy.min()) / (relevancy.max() - relevancy.min() + 1e-9) - 1, 0, 1)
        chosen = scaled > config.query.threshold
        truth = (object_ids if prompt["kind"] == "object" else part_ids) == regions[(prompt["prompt"], prompt["kind"])]
        union = (chosen | truth).sum()
        expected = 0.0 if union == 0 else 100.0 * (chosen & truth).sum() / union
        assert prompt["iou"] == pytest.approx(expected, abs=1e-6), prompt["prompt"]
    objects = [p["iou"] for p in scored["prompts"] if p["kind"] == "object"]
    assert scored["summary"]["object"]["miou"] == pytest.approx(float(np.mean(objects)))
