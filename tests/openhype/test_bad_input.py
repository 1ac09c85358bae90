"""Bad settings and damaged files, table-driven: each exits 2 with one line naming the key or file, no
traceback, and leaves the run exactly as it was."""

import fcntl
import os
from pathlib import Path

import pytest

from openhype.cli import main


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file below `folder` with its size and time, but the run's lock file (which a command that takes
    the lock leaves behind, empty of artifacts)."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != ".lock"}


def fails_cleanly(args: list[str], capsys, expected: str, run: Path | None = None) -> None:
    before = snapshot(run) if run is not None else None
    assert main(args) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "Traceback" not in error, error
    assert expected in error, error
    if run is not None:
        assert snapshot(run) == before


@pytest.mark.parametrize("verb, setting, key", [
    ("train", "train.feature_loss_weight=.inf", "train.feature_loss_weight"),
    ("train", "train.feature_loss_weight=.nan", "train.feature_loss_weight"),
    ("train", "train.steps=-5", "train.steps"),
    ("train", "query.aggregation=sotfmax", "query.aggregation"),
    ("train", "train.device=tpu", "train.device"),
    ("train", "field.splat.backend=foo", "field.splat.backend"),
    ("train-ae", "autoencoder.latent_dim=0", "autoencoder.latent_dim"),
    ("train-ae", "autoencoder.curvature=0", "autoencoder.curvature"),
    ("train-ae", "autoencoder.hidden_dims=[]", "autoencoder.hidden_dims"),
    ("eval", "query.threshold=.nan", "query.threshold"),
    ("eval", "query.canonical_phrases=[]", "query.canonical_phrases"),
    ("eval", "query.steps=0", "query.steps"),
    ("export", "field.nerf.rays_per_batch=0", "field.nerf.rays_per_batch"),
])
def test_bad_settings(run_copy, capsys, verb, setting, key):
    extra = [str(run_copy / "x.ply")] if verb == "export" else []
    fails_cleanly([verb, str(run_copy), *extra, "--set", setting], capsys, key, run_copy)


def test_train_ae_with_zero_epochs_keeps_the_trained_one(run_copy, capsys):
    fails_cleanly(["train-ae", str(run_copy), "--epochs", "0"], capsys, "autoencoder.epochs", run_copy)


@pytest.mark.parametrize("content, expected", [
    (b"\x00\x01\x02\xff\xfe binary", "not a text file"),
    (b"train:\n  steps: 3\n  steps: 4\n", "duplicate key"),
    (b"train: 5\n", "train: expected a mapping"),
    (b"[1, 2]\n", "top level must be a mapping"),
])
def test_bad_config_files(run_copy, tmp_path, capsys, content, expected):
    config = tmp_path / "bad.yaml"
    config.write_bytes(content)
    fails_cleanly(["train", str(run_copy), "--config", str(config)], capsys, expected, run_copy)
    fails_cleanly(["train", str(run_copy), "--config", str(tmp_path)], capsys, "is a folder", run_copy)


def test_a_binary_run_config_names_the_file(run_copy, capsys):
    (run_copy / "config.yaml").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    fails_cleanly(["train", str(run_copy)], capsys, "config.yaml: not a text file", run_copy)


@pytest.mark.parametrize("relative, verb", [
    ("field/splat/field.pt", "eval"),
    ("autoencoder/autoencoder.pt", "eval"),
    ("autoencoder/latents.npz", "train"),
    ("field/splat/checkpoint.pt", "train"),
    ("preprocess/train/00000.npz", "train-ae"),
])
def test_truncated_run_files_name_the_file(run_copy, capsys, relative, verb):
    path = run_copy / relative
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 3])
    args = [verb, str(run_copy), "--field", "splat", "--steps", "4"] if verb == "train" else \
        [verb, str(run_copy), "--force"] if verb == "train-ae" else [verb, str(run_copy), "--field", "splat"]
    fails_cleanly(args, capsys, Path(relative).name, run_copy)


def test_run_locations_that_cannot_be_runs(tiny_scene, run_copy, tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    fails_cleanly(["train", str(a_file)], capsys, "is a file")
    fails_cleanly(["preprocess", str(tiny_scene), str(tiny_scene)], capsys, "may not be the scene folder")
    fails_cleanly(["preprocess", str(tiny_scene), str(tiny_scene / "run")], capsys, "inside it")
    assert not (tiny_scene / "run").exists()


def test_a_second_writer_is_refused_while_the_first_holds_the_run(run_copy, capsys):
    handle = os.open(run_copy / ".lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(handle, b"`openhype train` (pid 1)")
        fails_cleanly(["train", str(run_copy), "--field", "splat", "--steps", "4", "--quiet"], capsys,
                      "in use by `openhype train`")
    finally:
        os.close(handle)
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "4", "--quiet"]) == 0


def test_outputs_follow_the_umask(run_copy):
    old = os.umask(0o022)
    try:
        assert main(["train", str(run_copy), "--field", "splat", "--steps", "4", "--quiet"]) == 0
    finally:
        os.umask(old)
    assert (run_copy / "field" / "splat" / "field.pt").stat().st_mode & 0o777 == 0o644
    assert (run_copy / "field" / "splat").stat().st_mode & 0o777 == 0o755
