"""The whole chain on a tiny synthetic scene, for every registered field, and resuming training."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from openhype.cli import main
from openhype.config import load_config
from openhype.pipeline import Run
from openhype.run_dir import RunPaths
from openhype.training import train_field
from representations.base import registered_fields

TINY_FIELDS = {
    "splat": [],
    "nerf": ["field.nerf.rays_per_batch=256", "field.nerf.compile=false"],
}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("chain")
    scene, run = root / "scene", root / "run"
    assert main(["synth", str(scene), "--train-views", "4", "--test-views", "2", "--width", "48",
                 "--height", "36", "--set", "synth.surface_points=1500"]) == 0
    assert main(["preprocess", str(scene), str(run), "--quiet"]) == 0
    assert main(["train-ae", str(run), "--epochs", "5", "--quiet"]) == 0
    return scene, run


@pytest.mark.parametrize("kind", registered_fields())
def test_chain_runs_for_every_field(tiny_run, kind):
    _, run = tiny_run
    overrides = [arg for item in TINY_FIELDS.get(kind, []) for arg in ("--set", item)]
    assert main(["train", str(run), "--field", kind, "--steps", "3", "--quiet", *overrides]) == 0
    assert main(["eval", str(run), "--field", kind, "--quiet"]) == 0
    results = json.loads((run / "eval" / "results.json").read_text())
    assert results["field"] == kind
    assert results["prompts"] and {p["kind"] for p in results["prompts"]} <= {"object", "part"}
    for group in ("overall", "object", "part"):
        assert 0.0 <= results["summary"][group]["miou"] <= 100.0
    assert results["protocol"]["box_filter"] == 1 and results["psnr"] > 0
    assert results["timings"]["query_ms_per_view"] > 0
    out = run / "pictures" / f"q-{kind}.png"
    assert main(["query", str(run), "legs of the red chair", "--view", "1", "--field", kind, "--out", str(out)]) == 0
    assert out.stat().st_size > 0
    assert main(["render", str(run), "--field", kind, "--out", str(run / f"r-{kind}.png")]) == 0


def test_bad_view_and_missing_stages_exit_2(tiny_run, tmp_path, capsys):
    _, run = tiny_run
    assert main(["query", str(run), "chair", "--view", "99", "--field", "splat"]) == 2
    assert "test views" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["train", str(empty), "--steps", "1", "--quiet"]) == 2
    assert "train-ae" in capsys.readouterr().err
    assert list(empty.iterdir()) == []


def test_resume_continues_from_the_checkpoint(tiny_run, tmp_path):
    _, run_dir = tiny_run
    config = load_config(None, TINY_FIELDS["splat"])
    run = Run(RunPaths(run_dir), config)
    checkpoint = tmp_path / "checkpoint.pt"
    from openhype.pipeline import new_field

    first = train_field(new_field(run, "splat"), run.scene, 2, checkpoint_path=checkpoint, checkpoint_every=1,
                        progress=False)
    assert torch.load(checkpoint, weights_only=False)["step"] == 2
    resumed = train_field(new_field(run, "splat"), run.scene, 4, checkpoint_path=checkpoint, checkpoint_every=1,
                          progress=False)
    assert len(resumed["rgb_loss"]) == 4 and resumed["rgb_loss"][:2] == first["rgb_loss"]
    straight = train_field(new_field(run, "splat"), run.scene, 4, progress=False)
    assert straight["rgb_loss"][:2] == first["rgb_loss"]
    assert resumed["rgb_loss"][2:] == pytest.approx(straight["rgb_loss"][2:], rel=1e-4)


def test_a_checkpoint_of_other_settings_is_not_resumed(tiny_run, tmp_path, capsys):
    _, run_dir = tiny_run
    run = Run(RunPaths(run_dir), load_config(None, TINY_FIELDS["splat"]))
    checkpoint = tmp_path / "checkpoint.pt"
    from openhype.pipeline import new_field

    train_field(new_field(run, "splat"), run.scene, 2, checkpoint_path=checkpoint, progress=False, fingerprint="a")
    again = train_field(new_field(run, "splat"), run.scene, 3, checkpoint_path=checkpoint, progress=False,
                        fingerprint="b")
    assert "training from scratch" in capsys.readouterr().err
    straight = train_field(new_field(run, "splat"), run.scene, 3, progress=False)
    assert again["rgb_loss"] == pytest.approx(straight["rgb_loss"], rel=1e-4)
    assert torch.load(checkpoint, weights_only=False)["fingerprint"] == "b"


def test_killed_training_continues_when_started_again(tiny_run):
    _, run = tiny_run
    command = [sys.executable, "-m", "openhype.cli", "train", str(run), "--field", "splat", "--steps", "40",
               "--set", "train.checkpoint_every=2", *sum((["--set", s] for s in TINY_FIELDS["splat"]), [])]
    checkpoint = run / "field" / "splat" / "checkpoint.pt"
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
