"""Fault injection: `preprocess`, `train-ae`, `train` and `export` killed (SIGKILL) at random moments leave
every finished artifact intact or absent, never half-written, and the same command run again completes."""

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from plyfile import PlyData

from openhype.mask_data import load_mask_data
from openhype.run_store import RunStore, digest_of

SEEDS = (0, 1)


def check_artifacts(run: Path) -> None:
    """Every stamped artifact is whole: its files load and match the digest its stamp records."""
    store = RunStore(run)
    if store.preprocess_stamp() is not None:
        load_mask_data(store.preprocess_dir)
    stamp = store.autoencoder_stamp()
    if stamp is not None:
        assert stamp.digest == digest_of(store.autoencoder_file.read_bytes(), store.latents_file.read_bytes())
        torch.load(store.autoencoder_file, weights_only=True)
    for folder in (run / "field").glob("*"):
        if folder.name.startswith("."):
            continue
        stamp = store.field_stamp(folder.name)
        if stamp is not None:
            assert stamp.digest == digest_of(store.field_file(folder.name).read_bytes())
            json.loads(store.train_info_file(folder.name).read_text())
        if store.checkpoint_file(folder.name).exists():
            assert torch.load(store.checkpoint_file(folder.name), weights_only=False)["step"] >= 1


def kill_at_random(command: list[str], delay: float) -> None:
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + delay
    while time.time() < deadline and process.poll() is None:
        time.sleep(0.05)
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGKILL)
    process.wait()


def openhype(*args: str) -> list[str]:
    return [sys.executable, "-m", "openhype.cli", *args]


@pytest.mark.parametrize("seed", SEEDS)
def test_killed_commands_leave_whole_artifacts_and_complete_when_rerun(run_copy, tiny_scene, tmp_path, seed):
    rng = random.Random(seed)
    run = str(run_copy)
    out = tmp_path / "export.ply"
    commands = [
        openhype("preprocess", str(tiny_scene), run, "--force", "--quiet"),
        openhype("train-ae", run, "--epochs", "40", "--force", "--quiet"),
        openhype("train", run, "--field", "splat", "--steps", "30", "--force", "--quiet",
                 "--set", "train.checkpoint_every=3"),
        openhype("export", run, str(out), "--field", "splat"),
    ]
    for command in commands:
        kill_at_random(command, rng.uniform(1.5, 6.0))  # after the imports (~1.5 s), somewhere in the work
        check_artifacts(run_copy)
        if out.exists():  # an export is whole or absent
            assert len(PlyData.read(str(out))["vertex"].data) > 0
        completed = subprocess.run(command, capture_output=True, text=True, timeout=300)
        assert completed.returncode == 0, completed.stderr[-2000:]
        check_artifacts(run_copy)
    assert not [p for p in [*run_copy.rglob("*"), *tmp_path.iterdir()] if ".partial-" in p.name]
    assert not (run_copy / ".lock").exists()
    assert RunStore(run_copy).field_stamp("splat").info["steps"] == 30 and out.exists()


def test_a_full_disk_during_train_is_one_line_and_keeps_the_earlier_field(run_copy, monkeypatch, capsys):
    import errno

    from openhype import atomic
    from openhype.cli import main

    store = RunStore(run_copy)
    before = store.field_file("splat").read_bytes()
    real = atomic.write_bytes

    def full(path, data):
        if Path(path).name == "field.pt":
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, data)

    monkeypatch.setattr(atomic, "write_bytes", full)
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "3", "--force", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "field.pt" in err[0]
    assert store.field_file("splat").read_bytes() == before  # the earlier field survived
