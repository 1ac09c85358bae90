"""The stages over a run on the tiny scene: every registered field through the CLI, reuse by stamps,
staleness, resuming training, and the device setting."""

import dataclasses
import io
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from benchmarks.probes.tracks import track_edges
from openhype.cli import main
from openhype.core.config_loader import load_config
from openhype.core.latents import encode_masks
from openhype.core.run_store import RunStore
from openhype.stages.mask_matching import consensus_targets, scored_matches, tracks
from openhype.stages.supervision import build_supervision, match_geometry, matched_targets
from openhype.stages.training import new_field, train_field
from representations.registry import registered_fields
from tests.conftest import smoke_overrides


@pytest.mark.parametrize("kind", registered_fields())
def test_chain_runs_for_every_field(run_copy, kind):
    run = run_copy
    assert main(["train", str(run), "--field", kind, "--steps", "3", "--quiet", *smoke_overrides(kind)]) == 0
    assert main(["eval", str(run), "--field", kind, "--quiet"]) == 0
    results = json.loads((run / "eval" / kind / "results.json").read_text())
    assert results["field"] == kind and results["train"]["steps"] == 3
    assert results["prompts"] and {p["kind"] for p in results["prompts"]} <= {"object", "part"}
    for group in ("overall", "object", "part"):
        assert 0.0 <= results["summary"][group]["miou"] <= 100.0
    assert results["protocol"]["box_filter"] == 1 and results["psnr"] > 0
    assert results["timings"]["query_ms_per_view"] > 0
    assert set(results["made_from"]) == {"autoencoder", "field"}
    out = run / "pictures" / f"q-{kind}.png"
    assert main(["query", str(run), "legs of the red chair", "--view", "1", "--field", kind, "--out", str(out)]) == 0
    assert out.stat().st_size > 0
    assert main(["render", str(run), "--field", kind, "--out", str(run / f"r-{kind}.png")]) == 0


def test_each_field_has_its_own_results_and_eval_changes_no_setting(run_copy):
    before = (run_copy / "config.yaml").read_text()
    for kind in registered_fields():
        assert main(["eval", str(run_copy), "--field", kind, "--quiet"]) == 0
    assert main(["eval", str(run_copy), "--field", "2d-baseline", "--quiet"]) == 0
    fields = {json.loads(path.read_text())["field"] for path in (run_copy / "eval").glob("*/results.json")}
    assert fields == set(registered_fields()) | {"2d-baseline"}
    assert (run_copy / "config.yaml").read_text() == before


def test_a_second_run_reuses_the_autoencoder_and_the_field(run_copy, capsys):
    store = RunStore(run_copy)
    stamp = store.autoencoder_stamp()
    assert main(["train-ae", str(run_copy), "--epochs", "5", "--quiet"]) == 0
    assert "reused" in capsys.readouterr().out and store.autoencoder_stamp() == stamp
    field_bytes = store.field_file("splat").read_bytes()
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "2", "--quiet"]) == 0
    assert "reused" in capsys.readouterr().out and store.field_file("splat").read_bytes() == field_bytes


def test_a_finished_field_of_other_settings_needs_force(run_copy, capsys):
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "2", "--quiet",
                 "--set", "train.feature_loss_weight=0.1"]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "1", "--quiet"]) == 2
    assert "2 steps" in capsys.readouterr().err
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "2", "--quiet", "--force",
                 "--set", "train.feature_loss_weight=0.1"]) == 0


def test_a_stale_field_is_refused_with_what_to_rerun(run_copy, capsys):
    assert main(["train-ae", str(run_copy), "--epochs", "3", "--quiet"]) == 0  # another auto-encoder
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet"]) == 2
    error = capsys.readouterr().err
    assert "another auto-encoder" in error and "openhype train" in error
    assert not (run_copy / "eval" / "splat").exists()


def test_bad_view_and_missing_stages_exit_2(tiny_run, tmp_path, capsys):
    assert main(["query", str(tiny_run), "chair", "--view", "99", "--field", "splat"]) == 2
    assert "test views" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["train", str(empty), "--steps", "1", "--quiet"]) == 2
    assert "train-ae" in capsys.readouterr().err
    assert list(empty.iterdir()) == []


@pytest.mark.gpu
def test_cuda_trains_through_densification_or_is_refused_naming_cuda(run_copy, capsys):
    if torch.cuda.is_available():  # on a GPU: past growth, splits and pruning (a device mix fails there)
        strategy = [f"field.splat.strategy.{key}" for key in ("refine_start_iter=2", "refine_every=3", "grow_grad2d=0")]
        assert main(["train", str(run_copy), "--field", "splat", "--steps", "12", "--quiet", "--force",
                     "--set", "train.device=cuda", *(arg for key in strategy for arg in ("--set", key))]) == 0
        assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--set", "query.device=cuda"]) == 0
        return
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "3", "--quiet",
                 "--set", "train.device=cuda"]) == 2
    assert "CUDA" in capsys.readouterr().err
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--set", "query.device=cuda"]) == 2
    assert "CUDA" in capsys.readouterr().err


def test_resume_continues_from_the_checkpoint(tiny_run):
    store = RunStore(tiny_run)
    config = load_config(None)
    saved = []

    def keep(checkpoint):  # serialised at once: the mapping holds the live tensors
        buffer = io.BytesIO()
        torch.save(checkpoint, buffer)
        saved.append(torch.load(io.BytesIO(buffer.getvalue()), weights_only=False))

    first = train_field(new_field(store, config, "splat"), store.scene(), 2, save_checkpoint=keep,
                        checkpoint_every=1,
                        progress=False)
    assert saved[-1]["step"] == 2
    resumed = train_field(new_field(store, config, "splat"), store.scene(), 4, resume=saved[-1], progress=False)
    assert len(resumed["rgb_loss"]) == 4 and resumed["rgb_loss"][:2] == first["rgb_loss"]
    straight = train_field(new_field(store, config, "splat"), store.scene(), 4, progress=False)
    assert straight["rgb_loss"][:2] == first["rgb_loss"]
    assert resumed["rgb_loss"][2:] == pytest.approx(straight["rgb_loss"][2:], rel=1e-4)
    # the schedule's cost by render size counts every step once, across the resumption too
    assert sum(count for count, _ in resumed["steps_at"].values()) == 4
    assert sum(seconds for _, seconds in resumed["steps_at"].values()) <= resumed["seconds"]


def test_consensus_targets_replace_the_targets_once_and_a_resumed_run_keeps_them(tiny_run):
    store = RunStore(tiny_run)
    config = load_config(None)
    original = build_supervision(store.mask_data(), store.latents(), config.train)
    calls = []

    def retarget(field):
        calls.append(field)
        return original.targets.flip(0), {"matches": 1}  # any other table: the loss must follow it

    saved = []

    def keep(checkpoint):
        buffer = io.BytesIO()
        torch.save(checkpoint, buffer)
        saved.append(torch.load(io.BytesIO(buffer.getvalue()), weights_only=False))

    first = train_field(new_field(store, config, "splat"), store.scene(), 2, supervision=original, progress=False,
                        retarget=retarget, retarget_step=1, checkpoint_every=1, save_checkpoint=keep)
    assert len(calls) == 1 and first["retarget"] == {"step": 1, "matches": 1}
    assert "targets" not in saved[0] and torch.equal(saved[1]["targets"], original.targets.flip(0))
    straight = train_field(new_field(store, config, "splat"), store.scene(), 2, supervision=original,
                           progress=False)
    assert first["feature_loss"][0] == straight["feature_loss"][0]
    assert first["feature_loss"][1] != straight["feature_loss"][1]
    resumed = train_field(new_field(store, config, "splat"), store.scene(), 3, supervision=original, progress=False,
                          resume=saved[1], retarget=retarget, retarget_step=1)
    assert len(calls) == 1 and len(resumed["rgb_loss"]) == 3  # the checkpoint's targets, not a second matching


def test_training_with_matched_consensus_reports_what_matching_found(run_copy):
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "3", "--quiet", "--force",
                 "--set", "train.consensus_at=0.4"]) == 0
    found = RunStore(run_copy).train_info("splat")["consensus_found"]
    assert found["step"] == 1 and found["matches"] > 0 and 0 < found["matched_share"] <= 1


def test_the_train_features_are_the_rows_the_latents_were_encoded_from(tiny_run):
    store = RunStore(tiny_run)
    features = store.mask_data().train_features()
    latents = store.latents()
    assert features.dtype == np.float32 and features.shape[0] == len(latents.targets)
    _, tangents, targets = encode_masks(store.autoencoder(), torch.from_numpy(features))
    np.testing.assert_allclose(targets.numpy(), latents.targets, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(tangents.numpy(), latents.tangents, rtol=1e-5, atol=1e-5)
    assert store.mask_data(splits=()).train_features().shape == (0, store.mask_data().encoder_dim)


def test_the_consensus_of_features_encodes_the_merged_features_and_keeps_unmatched_targets(tiny_run):
    store = RunStore(tiny_run)
    config = load_config(None)
    mask_data = store.mask_data()
    targets = build_supervision(mask_data, store.latents(), config.train).targets
    field = store.load_field("splat")
    cameras = [store.scene().frame(record.name).camera for record in mask_data.train]
    edges, _ = scored_matches(match_geometry(field, cameras, mask_data, config.train.consensus_match_scale),
                              config.train.consensus_overlap, config.train.consensus_depth_tolerance,
                              config.train.consensus_neighbours)
    assert len(edges) > 0

    def encode(features):
        return encode_masks(store.autoencoder(), features)[2]

    direct = dataclasses.replace(config.train, consensus_sets="matches")  # each mask with its matches
    merged, found = matched_targets(field, cameras, mask_data, targets, direct, encode=encode)
    assert found["matches"] == len(edges) and merged.shape == targets.shape and torch.isfinite(merged).all()
    features = torch.from_numpy(mask_data.train_features())
    matched = np.zeros(len(targets), dtype=bool)
    matched[edges.reshape(-1)] = True
    # an unmatched mask's feature is encoded again unchanged: its target is the auto-encoder's
    torch.testing.assert_close(merged[~matched], targets[~matched], rtol=1e-4, atol=1e-4)
    first = int(edges[0, 0])
    group = [first] + [int(b) for a, b in edges if a == first] + [int(a) for a, b in edges if b == first]
    mean_feature = torch.nn.functional.normalize(features[group].mean(0), dim=0)
    torch.testing.assert_close(merged[first], encode(mean_feature[None])[0], rtol=1e-4, atol=1e-4)
    averaged_targets, _ = matched_targets(field, cameras, mask_data, targets,
                                          dataclasses.replace(direct, consensus_space="targets"))
    torch.testing.assert_close(averaged_targets, consensus_targets(targets, edges))
    # consensus_weight=area: the matched masks weigh by their pixels (rows in the train records' order)
    pixels = torch.from_numpy(mask_data.train_mask_pixels()).double()
    assert len(pixels) == len(targets) and int(pixels[0]) == int(mask_data.train[0].masks[0].sum())
    by_area, _ = matched_targets(field, cameras, mask_data, targets,
                                 dataclasses.replace(direct, consensus_space="targets", consensus_weight="area"))
    torch.testing.assert_close(by_area, consensus_targets(targets, edges, weights=pixels))
    assert not torch.allclose(by_area, averaged_targets)
    # train.consensus_match_scale: the views are matched at that share of their resolution
    full = dataclasses.replace(direct, consensus_space="targets", consensus_match_scale=1.0)
    full_edges, _ = scored_matches(match_geometry(field, cameras, mask_data, 1.0), full.consensus_overlap,
                                   full.consensus_depth_tolerance, full.consensus_neighbours)
    assert match_geometry(field, cameras[:1], mask_data, 1.0)[0].camera.width == cameras[0].width
    torch.testing.assert_close(matched_targets(field, cameras, mask_data, targets, full)[0],
                               consensus_targets(targets, full_edges))
    # the default: each mask averaged over its track
    views = match_geometry(field, cameras, mask_data, config.train.consensus_match_scale)
    scored, scores = scored_matches(views, config.train.consensus_overlap, config.train.consensus_depth_tolerance,
                                    config.train.consensus_neighbours)
    labels = tracks(scored, scores, np.repeat(np.arange(len(views)), [view.count for view in views]))
    by_track, found = matched_targets(field, cameras, mask_data, targets,
                                      dataclasses.replace(config.train, consensus_space="targets"))
    torch.testing.assert_close(by_track, consensus_targets(targets, track_edges(labels)))
    assert found["tracks"] == len(np.unique(labels[np.isin(np.arange(len(labels)), scored)]))
    with pytest.raises(ValueError, match="consensus_space=features needs `encode`"):
        matched_targets(field, cameras, mask_data, targets, config.train)


def test_a_checkpoint_of_other_settings_is_not_resumed(run_copy, capsys):
    store = RunStore(run_copy)
    checkpoint = torch.load(store.checkpoint_file("splat"), weights_only=False)
    store.save_checkpoint("splat", {**checkpoint, "fingerprint": "other"})
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "3", "--quiet"]) == 0
    assert "training from scratch" in capsys.readouterr().err
    assert len(torch.load(store.checkpoint_file("splat"), weights_only=False)["history"]["rgb_loss"]) == 3


@pytest.mark.slow
def test_killed_training_continues_when_started_again(run_copy):
    command = [sys.executable, "-m", "openhype.cli", "train", str(run_copy), "--field", "splat", "--steps", "40",
               "--set", "train.checkpoint_every=2"]
    checkpoint = run_copy / "field" / "splat" / "checkpoint.pt"
    checkpoint.unlink(missing_ok=True)
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    deadline = time.time() + 240
    while not checkpoint.exists() and time.time() < deadline and process.poll() is None:
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    saved_step = torch.load(checkpoint, weights_only=False)["step"]
    assert 2 <= saved_step < 40
    completed = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert completed.returncode == 0, completed.stderr[-2000:]
    final = torch.load(checkpoint, weights_only=False)
    assert final["step"] == 40 and len(final["history"]["rgb_loss"]) == 40
    assert RunStore(run_copy).field_stamp("splat").info["steps"] == 40
