"""The lifting stage on a trained run: lifted per-Gaussian features made after training, what the 3D metric,
the export and `query --gaussians` answer with, and the anchor loss of training."""

import json

import torch

from openhype.cli import main
from openhype.core.config_loader import load_config
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation3d import evaluate_3d
from openhype.stages.lifting import BARELY_VISIBLE, gaussian_features, target_views, visibility
from openhype.stages.supervision import build_supervision
from openhype.stages.training import new_field, train_field


def test_training_lifts_the_final_targets_onto_the_gaussians(tiny_run):
    store = RunStore(tiny_run)
    field = store.load_field("splat")
    info = store.train_info("splat")["lift"]
    assert info["gaussians"] == field.num_gaussians and info["seconds"] >= 0 and 0 <= info["unseen"] < info["gaussians"]
    lifted, weight = field.lifted_features()
    assert int((weight <= 0).sum()) == info["unseen"]
    # each Gaussian's largest alpha * T over the train views, recorded with the lift
    cameras = [frame.camera for frame in store.scene().split("train")]
    torch.testing.assert_close(field.lifted_visibility(), visibility(field, cameras))
    assert int((field.lifted_visibility() < BARELY_VISIBLE).sum()) == info["barely_visible"]
    assert torch.isfinite(lifted).all() and not torch.equal(lifted, field.learned_features())
    # the targets training ended with (merged at step int(2 / 3) = 0, kept by the checkpoint): lifted again
    supervision = build_supervision(store.mask_data(), store.latents(), load_config().train)
    checkpoint = torch.load(store.field_dir("splat") / "checkpoint.pt", weights_only=False)
    supervision.targets = checkpoint["targets"]
    scene = store.scene()
    cameras = {frame.name: frame.camera for frame in scene.split("train")}
    again, _, _ = field.lift(target_views(supervision, cameras))
    torch.testing.assert_close(again, lifted, atol=1e-4, rtol=1e-4)


def test_the_3d_metric_scores_the_configured_features_over_all_and_opaque_gaussians(tiny_run):
    store, config = RunStore(tiny_run), load_config()
    lifted = evaluate_3d(store, config, "splat")
    learned = evaluate_3d(store, load_config(overrides=["query.gaussian_features=learned"]), "splat")
    assert lifted["features"] == "lifted" and learned["features"] == "learned"
    assert 0 < lifted["opaque"]["gaussians"] <= lifted["gaussians"]
    assert set(lifted["opaque"]["summary"]) == {"overall", "object", "part"}
    assert "opacity > 0.1" in lifted["counted"]
    barely = store.train_info("splat")["lift"]["barely_visible"]
    assert lifted["visible"]["gaussians"] == lifted["gaussians"] - barely
    assert set(lifted["visible"]["summary"]) == {"overall", "object", "part"}
    assert [p["selected"] for p in lifted["prompts"]] != [p["selected"] for p in learned["prompts"]]


def test_a_field_without_gaussians_offers_no_per_gaussian_features(tiny_run, capsys):
    field = RunStore(tiny_run).load_field("nerf")
    try:
        gaussian_features(field, "lifted", "field/nerf")
    except Exception as error:  # noqa: BLE001 - the type is what is checked
        assert type(error).__name__ == "InputError" and "no Gaussians" in str(error)
    else:
        raise AssertionError("a NeRF answered per-Gaussian features")
    assert main(["train", str(tiny_run), "--field", "nerf", "--steps", "2", "--quiet",
                 "--set", "train.gaussian_anchor=1", "--force"]) == 2
    assert "train.gaussian_anchor" in capsys.readouterr().err


def test_anchored_training_pulls_each_gaussian_towards_its_lift(run_copy):
    # features fast enough to settle in a few dozen steps (the default rate is tuned for 1000); no densification
    store = RunStore(run_copy)
    config = load_config(overrides=["field.splat.lr_features=0.3",
                                    "field.splat.densify=false"])
    supervision = build_supervision(store.mask_data(), store.latents(), config.train)
    scene = store.scene()
    cameras = {frame.name: frame.camera for frame in scene.split("train")}

    def gap(anchor: float) -> float:
        field = new_field(store, config, "splat")
        history = train_field(field, scene, 60, supervision=supervision, progress=False, gaussian_anchor=anchor)
        assert len(history["feature_loss"]) == 60 and torch.is_tensor(history["final_targets"])
        lifted, weight, _ = field.lift(target_views(supervision, cameras))
        seen = weight > 0
        return float((field.learned_features() - lifted)[seen].norm(dim=-1).median())

    anchored, free = gap(1.0), gap(0.0)
    print(f"median distance to the lift: anchored {anchored:.3f}, free {free:.3f}")
    assert anchored < 0.5 * free


def test_train_json_records_the_anchor_and_the_lift(run_copy):
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "3", "--quiet", "--force",
                 "--set", "train.gaussian_anchor=0.5"]) == 0
    info = json.loads((RunStore(run_copy).field_dir("splat") / "train.json").read_text())
    assert info["gaussian_anchor"] == 0.5 and info["lift"]["gaussians"] > 0
