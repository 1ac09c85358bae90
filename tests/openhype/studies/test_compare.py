"""compare on a tiny scene: both fields, an ablation, the 2D baseline, two seeds."""

import json

import pytest
import torch

from openhype.cli import main


@pytest.mark.slow
def test_compare_writes_one_row_per_field_and_variant(tmp_path):
    scene, out = tmp_path / "scene", tmp_path / "out"
    assert main(["synth", str(scene), "--train-views", "3", "--test-views", "1", "--width", "40",
                 "--height", "30", "--set", "synth.surface_points=800"]) == 0
    assert main(["compare", str(scene), str(out), "--fields", "splat,nerf", "--ablations", "max,hyperbolic,clip",
                 "--seeds", "2", "--quiet", "--set", "train.steps=2", "--set", "autoencoder.epochs=2",
                 "--set", "field.nerf.rays_per_batch=128", "--set", "field.nerf.compile=false"]) == 0
    table = json.loads((out / "compare.json").read_text())
    names = [row["name"] for row in table["rows"]]
    assert names == ["splat", "splat (max aggregation)", "splat (hyperbolic)", "splat (clip)", "nerf",
                     "nerf (max aggregation)", "nerf (hyperbolic)", "nerf (clip)", "2D baseline",
                     "2D baseline (max aggregation)"]
    papers = {row["name"]: row["paper"] for row in table["rows"]}
    # the default (extrapolated targets, tangent MSE) is none of the paper's rows; its aggregation is
    assert papers["splat"] == "" and papers["splat (max aggregation)"] == "Max"
    assert papers["nerf (hyperbolic)"] == "Hyperbolic" and papers["splat (clip)"] == "CLIP"
    assert papers["2D baseline"].startswith("2D")
    saved = torch.load(out / "seed-0" / "field" / "splat-clip" / "field.pt", weights_only=False)
    assert saved["config"]["feature_dim"] == 384  # a clip field renders the encoder's width
    assert table["seeds"] == 2 and all(len(v) == 2 for v in table["per_seed"].values())
    splat = table["rows"][0]
    assert splat["psnr"]["mean"] > 0 and splat["train_s"]["mean"] > 0
    # each seed's row is what `openhype eval` scores on that seed's run; the row is their mean and population std
    seeds = [row["part_miou"] for row in table["per_seed"]["splat"]]
    assert splat["part_miou"]["mean"] == pytest.approx(sum(seeds) / 2)
    assert splat["part_miou"]["std"] == pytest.approx(abs(seeds[0] - seeds[1]) / 2)
    for seed, value in enumerate(seeds):
        run = out / f"seed-{seed}"
        (run / "eval" / "splat" / "results.json").unlink(missing_ok=True)
        assert main(["eval", str(run), "--field", "splat", "--quiet"]) == 0
        results = json.loads((run / "eval" / "splat" / "results.json").read_text())
        assert results["summary"]["part"]["miou"] == pytest.approx(value, abs=1e-9)
    assert table["rows"][-2]["psnr"] is None  # the 2D baseline renders nothing
    markdown = (out / "compare.md").read_text()
    assert markdown.count("\n| ") == len(names) + 1 and "±" in markdown
    # the table names the settings it was made under
    assert table["settings"]["train.steps"] == 2 and table["settings"]["field.nerf.rays_per_batch"] == 128
    assert "`train.steps=2`" in markdown and "`autoencoder.epochs=2`" in markdown
    assert (out / "seed-0" / "field" / "nerf-hyperbolic" / "field.pt").exists()

    # a second run with the same settings reuses every recorded unit; a lost record redoes only its unit
    # (re-evaluating its field, which its stamp says is current)
    fields = sorted((out / "seed-0" / "field").glob("*/field.pt")) + [out / "seed-1/field/nerf-hyperbolic/field.pt"]
    written = {path: path.stat().st_mtime_ns for path in fields}  # the lost record's field is still current
    (out / "seed-1" / "compare" / "nerf-hyperbolic.json").unlink()
    assert main(["compare", str(scene), str(out), "--fields", "splat,nerf", "--ablations", "max,hyperbolic,clip",
                 "--seeds", "2", "--quiet", "--set", "train.steps=2", "--set", "autoencoder.epochs=2",
                 "--set", "field.nerf.rays_per_batch=128", "--set", "field.nerf.compile=false"]) == 0
    assert {path: path.stat().st_mtime_ns for path in fields} == written
    again = json.loads((out / "compare.json").read_text())
    assert [row["name"] for row in again["rows"]] == names
    assert again["per_seed"]["splat"] == table["per_seed"]["splat"]
    assert (out / "seed-1" / "compare" / "nerf-hyperbolic.json").exists()


def test_compare_rejects_unknown_fields_and_ablations(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["compare", str(tmp_path), str(out), "--fields", "mesh"]) == 2
    assert "mesh" in capsys.readouterr().err
    assert main(["compare", str(tmp_path), str(out), "--ablations", "dropout"]) == 2
    assert not out.exists()


@pytest.mark.parametrize("verb", ["compare", "sweep"])
@pytest.mark.parametrize("setting", ["train.seed=1", "autoencoder.seed=2", "preprocess.label_noise_seed=3"])
def test_a_study_refuses_a_seed_its_seeds_draw(tmp_path, capsys, verb, setting):
    out = tmp_path / "out"
    extra = ["--preset", "steps"] if verb == "sweep" else []
    assert main([verb, str(tmp_path), str(out), "--set", setting, *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and f"{setting}: set by --seeds" in err, err
    assert not out.exists()


def test_rows_carry_the_paper_names_of_their_supervision_and_aggregation():
    import dataclasses

    from openhype.core.config import Config
    from openhype.studies.compare import paper_row

    config = Config()
    paper_method = dataclasses.replace(config, train=dataclasses.replace(config.train, feature_loss="geodesic",
                                                                         consensus="none"))
    assert paper_row(paper_method, None) == "+ Extrap., Softmax"
    merged = dataclasses.replace(config, train=dataclasses.replace(config.train, feature_loss="geodesic"))
    assert paper_row(merged, None) == ""  # the paper's loss on merged targets is not the paper's method
    assert paper_row(paper_method, None, "max") == "+ Extrap., Max"
    assert paper_row(config, "extrapolated-geodesic") == "+ Extrap., Softmax"
    assert paper_row(config, "hyp-tangent") == "Hyp. Tan." and paper_row(config, None) == ""


def test_every_supervision_ablation_names_train_settings_and_the_component_ablations_keep_the_consensus():
    import dataclasses

    from openhype.core.config import TrainConfig
    from openhype.studies.compare import SUPERVISION_ABLATIONS

    for settings in SUPERVISION_ABLATIONS.values():
        dataclasses.replace(TrainConfig(), **settings)  # a key that is not a train setting raises
    assert SUPERVISION_ABLATIONS["geodesic-loss"] == {"feature_loss": "geodesic"}
    assert SUPERVISION_ABLATIONS["area-consensus"] == {"consensus_weight": "area"}
    assert SUPERVISION_ABLATIONS["full-res-matching"] == {"consensus_match_scale": 1.0}
    assert SUPERVISION_ABLATIONS["all-pairs-matching"] == {"consensus_neighbours": 0, "consensus_sets": "matches"}


def test_the_default_merges_the_views_features_the_ablations_their_targets_or_nothing(tmp_path):
    scene, out = tmp_path / "scene", tmp_path / "out"
    assert main(["synth", str(scene), "--train-views", "3", "--test-views", "1", "--width", "40",
                 "--height", "30", "--set", "synth.surface_points=800", "--quiet"]) == 0
    assert main(["compare", str(scene), str(out), "--fields", "splat,nerf", "--ablations",
                 "extrapolated-tangent-mse,target-consensus",
                 "--no-baseline", "--quiet", "--set", "train.steps=3", "--set", "train.consensus_at=0.4",
                 "--set", "autoencoder.epochs=2", "--set", "field.nerf.rays_per_batch=128",
                 "--set", "field.nerf.compile=false"]) == 0
    table = json.loads((out / "compare.json").read_text())
    assert [row["name"] for row in table["rows"]] == ["splat", "splat (extrapolated-tangent-mse)",
                                                      "splat (target-consensus)", "nerf",
                                                      "nerf (extrapolated-tangent-mse)", "nerf (target-consensus)"]
    # the default's row is what `openhype eval` scores on the run's splat
    run = out / "seed-0"
    (run / "eval" / "splat" / "results.json").unlink(missing_ok=True)
    assert main(["eval", str(run), "--field", "splat", "--quiet"]) == 0
    results = json.loads((run / "eval" / "splat" / "results.json").read_text())
    assert table["rows"][0]["overall_miou"]["mean"] == pytest.approx(results["summary"]["overall"]["miou"], abs=1e-9)
    for kind in ("splat", "nerf"):
        fields = out / "seed-0" / "field"
        merged = json.loads((fields / kind / "train.json").read_text())
        assert merged["consensus"] == "matched" and merged["consensus_found"]["step"] == 1
        assert merged["consensus_space"] == "features"
        targets = json.loads((fields / f"{kind}-target-consensus" / "train.json").read_text())
        assert targets["consensus_space"] == "targets" and targets["consensus_found"]["step"] == 1
        per_view = json.loads((fields / f"{kind}-extrapolated-tangent-mse" / "train.json").read_text())
        assert per_view["consensus"] == "none" and per_view["consensus_found"] is None


def test_an_autoencoder_row_trains_its_own_autoencoder_on_the_seeds_preprocessing(tmp_path):
    from openhype.core.run_store import RunStore

    scene, out = tmp_path / "scene", tmp_path / "out"
    assert main(["synth", str(scene), "--train-views", "3", "--test-views", "1", "--width", "40",
                 "--height", "30", "--set", "synth.surface_points=800", "--quiet"]) == 0
    assert main(["compare", str(scene), str(out), "--fields", "splat", "--ablations", "ae-boundary-all",
                 "--no-baseline", "--quiet", "--set", "train.steps=2", "--set", "autoencoder.epochs=2"]) == 0
    table = json.loads((out / "compare.json").read_text())
    assert [row["name"] for row in table["rows"]] == ["splat", "splat (ae-boundary-all)"]
    seed, ablated = RunStore(out / "seed-0"), RunStore(out / "seed-0" / "autoencoder-ablations" / "ae-boundary-all")
    # one preprocessing (the ablation's files are links to the seed's), two auto-encoders
    for name in ("manifest.json", "stamp.json"):
        assert (seed.preprocess_dir / name).stat().st_ino == (ablated.preprocess_dir / name).stat().st_ino
    assert seed.autoencoder_stamp().key != ablated.autoencoder_stamp().key
    assert ablated.saved_config()["autoencoder"]["boundary_masks"] == "all"
    assert (ablated.root / "field" / "splat" / "field.pt").exists()


def test_the_compare_verbs_help_lists_every_ablation_once():
    import argparse

    from openhype.studies.compare import ABLATIONS
    from openhype.verbs.compare import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    text = next(action.help for action in parser._actions if action.dest == "ablations")
    listed = text.split(":", 1)[1].split("(default")[0]
    names = [name.strip() for name in listed.split(",")]
    assert sorted(names) == sorted(ABLATIONS)  # the help is written by hand: the verb does not import the study


# every source of randomness of a run: the label encoder's noise, the auto-encoder's, the field's
SEEDED = ("preprocess.label_noise_seed", "autoencoder.seed", "train.seed")


def test_every_unit_of_a_seed_runs_with_that_seed_in_every_seeded_setting(tmp_path, monkeypatch):
    # compare's own loop, its two steps (`prepare_run`, `run_unit`) recording the config each is given in place
    # of running: every unit of seed S, of every kind, runs with S in every seeded setting, and the settings in
    # which the seeds' configs differ are the ones `SEEDED_KEYS` names (by which sweep refuses them)
    from types import SimpleNamespace

    import openhype.studies.compare as compare
    from openhype.core.config import Config
    from openhype.core.config_loader import changed_settings
    from openhype.core.run_store import RunStore

    ran: dict[tuple[str, str], dict] = {}  # (run directory, "prepare" or unit) -> the settings it ran with

    def prepare_run(scene, store, config, progress=True):
        ran[(store.root.name, "prepare")] = changed_settings(config)

    def run_unit(store, unit, progress=True):
        ran[(store.root.name, unit.name)] = changed_settings(unit.config)
        return compare.UnitResult({}, False, 0.0)

    monkeypatch.setattr(compare, "load_scene", lambda path: None)
    monkeypatch.setattr(compare, "prepare_run", prepare_run)
    monkeypatch.setattr(compare, "run_unit", run_unit)
    monkeypatch.setattr(RunStore, "mask_data", lambda store, splits=(): SimpleNamespace(encoder_dim=384,
                                                                                        encoder_name="label"))
    assert main(["compare", str(tmp_path / "scene"), str(tmp_path / "out"), "--fields", "splat,nerf",
                 "--ablations", "clip,all-pairs-matching,pixel-path,max", "--seeds", "3", "--quiet"]) == 0
    units = {unit for _, unit in ran}
    assert {"prepare", "splat", "splat-clip", "nerf-all-pairs-matching", "splat-pixel-path", "2d-baseline"} <= units
    assert set(ran) == {(f"seed-{seed}", unit) for seed in range(3) for unit in units}
    for (run, unit), settings in ran.items():
        seed, first = int(run.removeprefix("seed-")), ran[("seed-0", unit)]
        # seed 0 is the defaults: the seeded settings are not among those changed
        assert {key: settings.get(key, 0) for key in SEEDED} == dict.fromkeys(SEEDED, seed), (run, unit)
        drawn = {key for key in settings.keys() | first.keys() if settings.get(key) != first.get(key)}
        assert drawn == (set(compare.SEEDED_KEYS) if seed else set()), (run, unit, drawn)
    assert compare.seed_config_of(Config(), 0) == Config()
