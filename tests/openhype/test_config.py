"""YAML config into dataclasses: unknown keys are errors, --set overrides, the resolved config is written."""

import subprocess
import sys

import pytest
import yaml

from openhype.cli import main
from openhype.config import Config, dump_config, load_config
from openhype.errors import InputError


def test_defaults_and_overrides(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("train:\n  steps: 7\nfield:\n  kind: nerf\n")
    config = load_config(path, ["train.feature_loss_weight=0.5", "query.canonical_phrases=[a, b]"])
    assert config.train.steps == 7 and config.field.kind == "nerf"
    assert config.train.feature_loss_weight == 0.5 and config.query.canonical_phrases == ("a", "b")
    assert config.autoencoder == Config().autoencoder


def test_exponents_without_a_dot_are_numbers(tmp_path):
    # PyYAML reads 3e-2 as a string (YAML 1.1 wants 3.0e-2); users write it either way
    path = tmp_path / "run.yaml"
    path.write_text("field:\n  nerf:\n    lr_feature: 3e-2\n")
    config = load_config(path, ["field.splat.lr_features=5E-2"])
    assert config.field.nerf.lr_feature == 0.03 and config.field.splat.lr_features == 0.05
    with pytest.raises(InputError, match="field.nerf.lr_feature"):
        load_config(None, ["field.nerf.lr_feature=nan"])


@pytest.mark.parametrize("text, message", [
    ("train:\n  stepz: 3\n", "stepz"),
    ("nonsense: 1\n", "nonsense"),
    ("train:\n  steps: many\n", "train.steps"),
    ("- a list\n", "mapping"),
])
def test_bad_files_name_the_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        load_config(path)


def test_bad_overrides_name_the_key():
    with pytest.raises(InputError, match="field.splat.nope"):
        load_config(None, ["field.splat.nope=1"])
    with pytest.raises(InputError, match="key=value"):
        load_config(None, ["train.steps"])


def test_round_trip_of_the_resolved_config(tmp_path):
    config = load_config(None, ["train.steps=11", "field.kind=nerf"])
    path = tmp_path / "config.yaml"
    path.write_text(dump_config(config))
    assert load_config(path) == config
    assert yaml.safe_load(path.read_text())["train"]["steps"] == 11


def test_cli_help_and_bad_config_exit_code(tmp_path, capsys):
    completed = subprocess.run([sys.executable, "-m", "openhype.cli", "--help"], capture_output=True, text=True)
    assert completed.returncode == 0
    for verb in ("synth", "preprocess", "train-ae", "train", "eval", "query", "render"):
        assert verb in completed.stdout
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  stepz: 3\n")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    assert main(["train-ae", str(run_dir), "--config", str(bad)]) == 2
    assert "stepz" in capsys.readouterr().err
    assert list(run_dir.iterdir()) == []
