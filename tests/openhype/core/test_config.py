"""YAML config into dataclasses: unknown keys are errors, --set overrides, the resolved config is written."""

import subprocess
import sys

import pytest
import yaml

from openhype.cli import main
from openhype.core.config import Config
from openhype.core.config_loader import changed_settings, dump_config, load_config
from openhype.core.errors import InputError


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
    assert config.field.of("nerf").lr_feature == 0.03 and config.field.of("splat").lr_features == 0.05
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


@pytest.mark.parametrize("override, key, allowed", [
    ("query.aggregation=sotfmax", "query.aggregation", "softmax, max, mean, sum"),
    ("train.feature_loss=l2", "train.feature_loss", "geodesic"),
    ("preprocess.masks=sam2", "preprocess.masks", "classical"),
    ("field.kind=mesh", "field.kind", "splat"),
    ("field.splat.backend=foo", "field.splat.backend", "gsplat"),
    ("train.device=tpu", "train.device", "cuda"),
])
def test_choices_are_checked_when_the_config_loads(override, key, allowed):
    with pytest.raises(InputError, match=key) as error:
        load_config(None, [override])
    assert allowed in str(error.value)


@pytest.mark.parametrize("override, key", [
    ("train.feature_loss_weight=.inf", "train.feature_loss_weight"),
    ("train.feature_loss_weight=.nan", "train.feature_loss_weight"),
    ("train.feature_loss_weight=-1", "train.feature_loss_weight"),
    ("train.steps=-5", "train.steps"),
    ("train.checkpoint_every=0", "train.checkpoint_every"),
    ("autoencoder.latent_dim=0", "autoencoder.latent_dim"),
    ("autoencoder.curvature=0", "autoencoder.curvature"),
    ("autoencoder.curvature=.nan", "autoencoder.curvature"),
    ("autoencoder.temperature=0", "autoencoder.temperature"),
    ("autoencoder.hidden_dims=[]", "autoencoder.hidden_dims"),
    ("autoencoder.images_per_batch=0", "autoencoder.images_per_batch"),
    ("autoencoder.epochs=0", "autoencoder.epochs"),
    ("autoencoder.lr=-1", "autoencoder.lr"),
    ("query.threshold=.nan", "query.threshold"),
    ("query.steps=0", "query.steps"),
    ("query.decode_batch=0", "query.decode_batch"),
    ("query.relevancy_temperature=0", "query.relevancy_temperature"),
    ("query.canonical_phrases=[]", "query.canonical_phrases"),
    ("field.splat.feature_dim=0", "field.splat.feature_dim"),
    ("field.splat.sh_degree=9", "field.splat.sh_degree"),
    ("field.splat.strategy.refine_every=0", "field.splat.strategy.refine_every"),
    ("field.nerf.rays_per_batch=0", "field.nerf.rays_per_batch"),
    ("field.nerf.log2_table_size=40", "field.nerf.log2_table_size"),
])
def test_values_outside_their_domain_are_refused_naming_the_key(override, key):
    with pytest.raises(InputError, match=key):
        load_config(None, [override])


def test_duplicate_yaml_keys_are_refused(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text("train:\n  steps: 3\n  steps: 4\n")
    with pytest.raises(InputError, match="duplicate key 'steps'"):
        load_config(path)


def test_a_wrong_section_names_the_file_not_a_flag(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("train: 5\n")
    with pytest.raises(InputError, match="train: expected a mapping") as error:
        load_config(path)
    assert "--set" not in str(error.value)


def test_a_bad_setting_on_train_exits_2_and_writes_nothing(run_copy, capsys):
    before = (run_copy / "config.yaml").read_bytes()
    assert main(["train", str(run_copy), "--set", "query.aggregation=sotfmax", "--quiet"]) == 2
    error = capsys.readouterr().err
    assert "query.aggregation" in error and "Traceback" not in error and error.count("\n") == 1
    assert (run_copy / "config.yaml").read_bytes() == before


def test_changed_settings_names_exactly_the_keys_that_differ_from_the_defaults():
    assert changed_settings(Config()) == {}
    config = load_config(None, ["preprocess.masks=classical", "field.splat.lr_features=0.0123", "train.steps=1000"])
    # train.steps=1000 is the default: not a change
    assert changed_settings(config) == {"preprocess.masks": "classical", "field.splat.lr_features": 0.0123}


BILLION_LAUGHS = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + k)}: &{chr(98 + k)} [{', '.join(['*' + chr(97 + k)] * 10)}]\n" for k in range(8)) + \
    "train:\n  steps: *i\n"


def test_aliases_are_refused_at_once_naming_the_file(tmp_path, capsys):
    import time

    path = tmp_path / "laughs.yaml"
    path.write_text(BILLION_LAUGHS)
    started = time.perf_counter()
    with pytest.raises(InputError, match=r"laughs.yaml: not valid YAML \(.*alias \(\*a\)"):
        load_config(path)
    with pytest.raises(InputError, match=r"alias"):
        load_config(overrides=["train.steps=*a"])
    assert time.perf_counter() - started < 1.0
    assert main(["synth", str(tmp_path / "s"), "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert "laughs.yaml" in err and "Traceback" not in err and len(err) < 400
    plain = tmp_path / "anchor.yaml"  # an anchor without an alias is plain YAML
    plain.write_text("train: &t\n  steps: 7\n")
    assert load_config(plain).train.steps == 7


def test_settings_added_after_artifacts_were_keyed_are_left_out_of_the_keys_at_their_earlier_values():
    import dataclasses

    from openhype.core.config import Config
    from openhype.core.config_loader import EARLIER_VALUES, keyed_dict, to_dict

    config = Config()
    keyed, plain = keyed_dict(config), to_dict(config)
    for section, earlier in EARLIER_VALUES.items():
        for key, value in earlier.items():
            at_earlier = keyed_dict(dataclasses.replace(config, **{section: dataclasses.replace(
                getattr(config, section), **{key: value})}))
            assert key not in at_earlier[section], (section, key)
            # at the default too, except where the default changed since (the auto-encoder's arithmetic)
            assert (key in keyed[section]) == (plain[section][key] != value), (section, key)
    assert keyed["autoencoder"]["precision"] == "float64"
    assert keyed["train"]["consensus_at"] == plain["train"]["consensus_at"]  # every other setting is keyed
    assert keyed["field"] == plain["field"]
    changed = dataclasses.replace(config, train=dataclasses.replace(config.train, consensus_weight="area",
                                                                    consensus_match_scale=1.0),
                                  preprocess=dataclasses.replace(config.preprocess, label_model="clip-like"))
    keyed = keyed_dict(changed)
    assert keyed["train"]["consensus_weight"] == "area" and keyed["train"]["consensus_match_scale"] == 1.0
    assert keyed["preprocess"]["label_model"] == "clip-like"
