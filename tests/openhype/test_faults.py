"""Fault injection: `preprocess`, `train-ae`, `train` and `export` killed (SIGKILL) at random moments leave
every finished artifact intact or absent, never half-written, and the same command run again completes."""

import fcntl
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

from openhype.core.mask_data import load_mask_data
from openhype.core.run_store import RunStore, digest_of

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
@pytest.mark.slow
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
    handle = os.open(run_copy / ".lock", os.O_RDWR)  # kept, and held by no one
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    finally:
        os.close(handle)
    assert RunStore(run_copy).field_stamp("splat").info["steps"] == 30 and out.exists()


def test_a_full_disk_during_train_is_one_line_and_keeps_the_earlier_field(run_copy, monkeypatch, capsys):
    import errno

    from openhype.cli import main
    from openhype.core import atomic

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



# runs the command in a mount namespace of its own where the folders $1 and $2 are mounted read-only on
# themselves: a real read-only file system (EROFS) for root and for anyone else, gone with the process
READ_ONLY = ["unshare", "--map-root-user", "--mount", "sh", "-c",
             'for d in "$1" "$2"; do mount --bind "$d" "$d" && mount -o remount,ro,bind "$d" || exit 99; done; '
             'shift 2; exec "$@"', "sh"]


@pytest.mark.slow
def test_a_read_only_run_or_output_is_refused_before_any_work(run_copy, tmp_path):
    run, place = run_copy, tmp_path / "place"
    place.mkdir()
    before = {str(p): p.stat().st_mtime_ns for p in run.rglob("*")}
    commands = {
        "train": ["train", str(run), "--field", "splat", "--steps", "2", "--force", "--quiet"],
        "train-ae": ["train-ae", str(run), "--epochs", "2", "--force", "--quiet"],
        "eval": ["eval", str(run), "--field", "splat", "--quiet"],
        "query": ["query", str(run), "chair", "--field", "splat"],
        "query --gaussians": ["query", str(run), "chair", "--field", "splat", "--gaussians", str(place / "q.ply")],
        "export": ["export", str(run), str(place / "sub" / "e.ply"), "--field", "splat"],
        "render": ["render", str(run), "--field", "splat", "--out", str(place / "r.png")],
    }
    for name, command in commands.items():
        started = time.monotonic()
        done = subprocess.run([*READ_ONLY, str(run), str(place), *openhype(*command)], capture_output=True,
                              text=True, timeout=120)
        seconds = time.monotonic() - started
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1, (name, done.returncode, done.stderr[-2000:])
        assert "Read-only file system" in lines[0] and (str(run) in lines[0] or str(place) in lines[0]), (name, lines)
        assert seconds < 30, (name, seconds)  # the imports and the check: no training, scoring or decoding
    assert {str(p): p.stat().st_mtime_ns for p in run.rglob("*")} == before and not any(place.iterdir())
