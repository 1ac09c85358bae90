"""openhype sweep on the tiny scene: serial and Ray runs give the same records, a killed or damaged sweep
redoes only what is missing, and bad input stops before anything is written. One local Ray for the
module (the Ray test); every other run is serial."""

from __future__ import annotations

import fnmatch
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from openhype.cli import main

ROOT = Path(__file__).resolve().parents[3]
# two run directories (the auto-encoder loss), each with one field that both query.steps settings evaluate
GRID = ["--set-grid", "query.steps=10,20", "--set-grid", "autoencoder.loss=distance_angle,distance",
        "--set", "train.steps=2", "--set", "autoencoder.epochs=2"]
TIMINGS = ("train_s", "query_ms_per_view", "lift_s")  # what two runs of one unit may not share


def quality(rows: dict) -> dict:
    """A unit's rows without their timings."""
    return {label: {k: v for k, v in row.items() if k not in TIMINGS} for label, row in rows.items()}


def records(out: Path) -> dict[str, dict]:
    """RUN/compare/NAME.json of every run directory under `out` (keyed RUN/NAME, RUN relative to out)."""
    return {str(path.relative_to(out)): json.loads(path.read_text()) for path in sorted(out.rglob("sweep-*.json"))}


def mtimes(folder: Path, pattern: str = "*") -> dict[str, int]:
    """Modification times of the files matching `pattern` under `folder`, relative paths as keys. The tree may
    be changing under a running sweep (its temporary folders come and go), so what vanishes while it is being
    walked is skipped: os.walk ignores folders that are gone, and a file gone before its stat is left out."""
    found = {}
    for root, _, names in os.walk(folder):
        for name in fnmatch.filter(names, pattern):
            path = Path(root) / name
            try:
                found[str(path.relative_to(folder))] = path.stat().st_mtime_ns
            except FileNotFoundError:
                continue
    return dict(sorted(found.items()))


@pytest.fixture(scope="module")
def serial(tiny_scene, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "serial"
    assert main(["sweep", str(tiny_scene), str(out), *GRID, "--quiet"]) == 0
    return out


def test_a_serial_sweep_shares_run_directories_and_trained_fields(serial, tiny_scene):
    scene = serial / tiny_scene.name
    assert sorted(p.name for p in serial.iterdir()) == sorted(["sweep-query.steps.png", "sweep.json", "sweep.md",
                                                              "sweep-autoencoder.loss.png", tiny_scene.name])
    # the default loss is the base config's: OUT/SCENE/seed-0; the other one has a folder of its own
    assert sorted(p.name for p in scene.iterdir()) == ["autoencoder.loss=distance", "seed-0"]
    for run in (scene / "seed-0", scene / "autoencoder.loss=distance" / "seed-0"):
        assert [p.name for p in (run / "field").iterdir()] == ["splat"]  # both query.steps settings evaluate it
        assert len(list((run / "compare").glob("sweep-*.json"))) == 2
    table = json.loads((serial / "sweep.json").read_text())
    assert [row["setting"] for row in table["settings"]] == [
        "query.steps=10, autoencoder.loss=distance_angle", "query.steps=10, autoencoder.loss=distance",
        "query.steps=20, autoencoder.loss=distance_angle", "query.steps=20, autoencoder.loss=distance"]
    assert all(row["units"] == 1 and 0 <= row["overall_miou"]["mean"] <= 100 for row in table["settings"])
    markdown = (serial / "sweep.md").read_text()
    assert markdown.count("\n| ") == 4 + 1 and "object mIoU" in markdown
    assert (serial / "sweep-query.steps.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.ray
def test_ray_gives_the_records_of_the_serial_sweep(serial, tiny_scene, tmp_path, capsys):
    out = tmp_path / "ray"
    assert main(["sweep", str(tiny_scene), str(out), *GRID, "--executor", "ray", "--workers", "2", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "sweep: 4/4 units done, 0 running, 0 queued" in err and "left" in err
    mine, theirs = records(out), records(serial)
    assert mine.keys() == theirs.keys() and len(mine) == 4
    for run in {Path(name).parents[1] for name in mine}:  # each auto-encoder trained once, before its units
        digest = json.loads((out / run / "autoencoder" / "stamp.json").read_text())["digest"]
        assert [r["inputs"]["autoencoder"] for name, r in mine.items() if Path(name).parents[1] == run] == [digest] * 2
    for name in mine:
        assert mine[name]["settings"]["config"] == theirs[name]["settings"]["config"]
        assert quality(mine[name]["rows"]) == quality(theirs[name]["rows"]), name
    units = [(u["setting"], quality({"": u["metrics"]})) for u in json.loads((out / "sweep.json").read_text())["units"]]
    assert units == [(u["setting"], quality({"": u["metrics"]}))
                     for u in json.loads((serial / "sweep.json").read_text())["units"]]


def test_a_lost_record_and_field_are_all_that_is_redone(serial, tiny_scene, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(serial, out)
    run = out / tiny_scene.name / "autoencoder.loss=distance" / "seed-0"
    lost = "sweep-splat-query.steps=10+autoencoder.loss=distance.json"
    before = records(out)
    (run / "compare" / lost).unlink()
    shutil.rmtree(run / "field" / "splat")  # a lost field: its decoded Gaussians are made again with it
    shutil.rmtree(run / "cache", ignore_errors=True)
    # run.json and config.yaml are rewritten by every run (as compare does), the lock file names its holder;
    # nothing else may change
    kept = {path: stamp for path, stamp in mtimes(out / tiny_scene.name).items()
            if not path.endswith(("run.json", "config.yaml", ".lock"))}
    capsys.readouterr()
    assert main(["sweep", str(tiny_scene), str(out), *GRID, "--quiet"]) == 0
    err = capsys.readouterr().err
    redone = [line for line in err.splitlines() if "[query.steps=10, autoencoder.loss=distance]" in line]
    assert err.count(": recorded)") == 3 and len(redone) == 1 and not redone[0].endswith("recorded)")
    after = mtimes(out / tiny_scene.name)
    assert {path: after[path] for path in kept} == kept  # the other fields, the shared stages, other records
    assert (run / "field" / "splat" / "field.pt").exists()
    assert {name: quality(r["rows"]) for name, r in records(out).items()} == \
        {name: quality(r["rows"]) for name, r in before.items()}


@pytest.mark.slow
def test_a_killed_sweep_run_again_does_only_the_missing_units(tiny_scene, tmp_path):
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "openhype.cli", "sweep", str(tiny_scene), str(out), *GRID, "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (out.is_dir() and mtimes(out, "sweep-*.json")) and process.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    finished = mtimes(out, "sweep-*.json")  # records, not the temporary of one being written
    assert 1 <= len(finished) < 4 and not (out / "sweep.json").exists()
    done = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stderr.count(": recorded)") == len(finished)
    assert {path: stamp for path, stamp in mtimes(out, "sweep-*.json").items() if path in finished} == finished
    assert len(records(out)) == 4 and (out / "sweep.json").exists()


def test_the_grid_of_each_preset_and_where_its_units_go(tiny_scene, tmp_path):
    from openhype.core.config import Config
    from openhype.core.config_loader import to_dict
    from openhype.studies.sweep.grid import PRESETS, grid_axes, grid_settings
    from openhype.studies.sweep.plan import plan_sweep

    base = Config()
    sizes = {name: len(grid_settings(to_dict(base), grid_axes(name, []))) for name in PRESETS}
    assert sizes == {"latent-dim": 4, "steps": 3, "ae-loss": 3, "aggregation": 4, "negatives": 3, "noisy-views": 4}
    latent = grid_settings(to_dict(base), grid_axes("latent-dim", []))
    assert [(s.config.autoencoder.latent_dim, *(s.config.field.of(kind).feature_dim for kind in ("splat", "nerf")))
            for s in latent] == [(3, 3, 3), (16, 16, 16), (32, 32, 32), (64, 64, 64)]
    chains = plan_sweep([("tiny", tiny_scene)], latent, base, ["splat"], 1, tmp_path)
    assert [chain.run.relative_to(tmp_path).as_posix() for chain in chains] == [
        "tiny/autoencoder.latent_dim=3/seed-0", "tiny/autoencoder.latent_dim=16/seed-0", "tiny/seed-0",
        "tiny/autoencoder.latent_dim=64/seed-0"]
    # with no noisy views the noise does not matter: those two settings share the base run directory
    noisy = grid_settings(to_dict(base), grid_axes("noisy-views", []))
    chains = plan_sweep([("tiny", tiny_scene)], noisy, base, ["splat", "nerf"], 2, tmp_path)
    runs = [chain.run.relative_to(tmp_path).as_posix() for chain in chains]
    assert runs[:2] == ["tiny/seed-0", "tiny/seed-1"] and len(runs) == 6
    assert runs[2] == "tiny/preprocess.noisy_view_fraction=0.33+preprocess.noisy_view_sigma=0.2/seed-0"
    assert [len(chain.units) for chain in chains] == [4, 4, 2, 2, 2, 2]
    assert chains[0].tasks[0].unit is None and {t.unit.variant for t in chains[0].units} == {None}
    seeded = chains[1].units[0].config  # seed 1 draws every source of randomness with 1
    assert (seeded.preprocess.label_noise_seed, seeded.autoencoder.seed, seeded.train.seed) == (1, 1, 1)
    # a swept training key trains its own field where it is not the base config's value
    losses = grid_settings(to_dict(base), grid_axes(None, ["train.feature_loss=tangent_mse,geodesic"]))
    (chain,) = plan_sweep([("tiny", tiny_scene)], losses, base, ["splat"], 1, tmp_path)
    assert [task.unit.variant for task in chain.units] == [None, "train.feature_loss=geodesic"]


def test_a_clip_target_keeps_its_own_feature_width():
    from openhype.core.config import Config
    from openhype.core.config_loader import to_dict
    from openhype.studies.sweep.grid import grid_axes, grid_settings

    base = to_dict(Config())
    base["train"]["target"] = "clip"
    base["field"]["splat"]["feature_dim"] = 384
    settings = grid_settings(base, grid_axes(None, ["autoencoder.latent_dim=8"]))
    assert settings[0].config.field.of("splat").feature_dim == 384


@pytest.mark.parametrize("extra, expected", [
    (["--set-grid", "query.stepz=10,20"], "query.stepz"),
    (["--set-grid", "query.steps="], "empty list of values"),
    (["--set-grid", "query.steps"], "expected KEY=V1,V2"),
    (["--set-grid", "query.steps=10,,20"], "not valid YAML"),
    (["--set-grid", "query.steps=10,0"], "query.steps: 0 is out of range"),
    (["--set-grid", "query.aggregation=softmax,median"], "query.aggregation: 'median' is not one of"),
    (["--set-grid", "autoencoder.loss=distance,cosine"], "autoencoder.loss"),
    (["--set-grid", "preprocess.noisy_view_fraction=0,1.5"], "preprocess.noisy_view_fraction"),
    (["--set-grid", "query.steps=10,10"], "given twice"),
    (["--preset", "steps", "--set-grid", "query.steps=5,6"], "swept twice"),
    (["--preset", "sizes"], "--preset: unknown 'sizes'"),
    ([], "nothing to sweep"),
    (["--set-grid", "synth.width=32,64"], "synth.width"),
    (["--set-grid", "field.kind=splat,nerf"], "--fields"),
    (["--preset", "steps", "--fields", "mesh"], "--fields: unknown mesh"),
    (["--preset", "steps", "--seeds", "0"], "--seeds"),
    (["--preset", "steps", "--executor", "dask"], "--executor: unknown 'dask'"),
    (["--preset", "steps", "--ray-address", "127.0.0.1:1"], "only with --executor ray"),
    (["--preset", "steps", "--executor", "ray", "--ray-address", "127.0.0.1:1"], "unreachable"),
    (["--preset", "steps", "--executor", "ray", "--ray-address", "nowhere"], "expected HOST:PORT"),
    (["--preset", "steps", "--set", "train.device=tpu"], "train.device"),
])
def test_bad_input_stops_before_anything_is_written(tiny_scene, tmp_path, capsys, extra, expected):
    out = tmp_path / "out"
    assert main(["sweep", str(tiny_scene), str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and expected in err, err
    assert not out.exists()


def test_a_plan_of_a_million_units_is_refused_at_once_unless_asked(tiny_scene, tmp_path, capsys):
    out = tmp_path / "out"
    huge = ["--set-grid", "train.steps=" + ",".join(map(str, range(1, 1001))),
            "--set-grid", "train.checkpoint_every=" + ",".join(map(str, range(1, 1001)))]
    start = time.monotonic()
    assert main(["sweep", str(tiny_scene), str(out), *huge]) == 2
    assert time.monotonic() - start < 5  # counted from the axes: no grid point is built
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "plans 1,000,000 units" in err and "--max-units 1,000" in err, err
    assert not out.exists()
    # a bound raised past the plan lets it on to the next check (here: a bad value, found before any work)
    assert main(["sweep", str(tiny_scene), str(out), "--set-grid", "query.steps=10,20,0", "--max-units", "3"]) == 2
    captured = capsys.readouterr()
    assert "plans 3 unit(s)" in captured.out and "query.steps: 0 is out of range" in captured.err
    assert main(["sweep", str(tiny_scene), str(out), "--set-grid", "query.steps=10,20,30", "--seeds", "2",
                 "--max-units", "5"]) == 2
    assert "plans 6 units" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("scenes, expected", [("{tmp}/nowhere", "scene not found"),
                                               ("{scene},{tmp}/nowhere", "scene not found"),
                                               ("{scene},{scene}", "two scenes are named"),
                                               ("{tmp}", "no scene found")])
def test_scenes_that_do_not_exist_are_bad_input(tiny_scene, tmp_path, capsys, scenes, expected):
    out = tmp_path / "out"
    scenes = scenes.format(tmp=tmp_path, scene=tiny_scene)
    assert main(["sweep", scenes, str(out), "--preset", "steps"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err, err
    assert not out.exists()


def test_the_table_is_the_mean_and_std_over_seeds_and_scenes(tiny_scene, tmp_path):
    from openhype.core.config import Config
    from openhype.core.config_loader import to_dict
    from openhype.studies.sweep.grid import grid_axes, grid_settings
    from openhype.studies.sweep.plan import plan_sweep
    from openhype.studies.sweep.report import sweep_markdown, sweep_table
    from openhype.studies.sweep.tasks import TaskResult

    base, axes = Config(), grid_axes("steps", [])
    settings = grid_settings(to_dict(base), axes)
    scenes = [("a", tiny_scene), ("b", tiny_scene)]
    chains = plan_sweep(scenes, settings, base, ["splat"], 2, tmp_path)
    assert len(chains) == 4 and all(len(chain.units) == 3 for chain in chains)
    metrics = lambda value: {"object_miou": value, "object_acc": 2 * value, "part_miou": None}
    results = [[TaskResult({}, False, 1.0)] + [TaskResult({"splat": metrics(10.0 * (c + 1) + t)}, False, 1.0)
                                               for t in range(3)] for c in range(len(chains))]
    table = sweep_table(scenes, 2, ["splat"], "steps", axes, settings, chains, results, tmp_path, "enc")
    first = table["settings"][0]  # query.steps=10 in chains 0..3: 10, 20, 30, 40
    assert first["units"] == 4 and first["object_miou"] == {"mean": 25.0, "std": pytest.approx(11.18, abs=0.01)}
    assert first["object_acc"]["mean"] == 50.0 and first["part_miou"] is None
    assert {u["scene"] for u in table["units"]} == {"a", "b"} and {u["seed"] for u in table["units"]} == {0, 1}
    assert "| 10 | 25.0 ± 11.2 | 50.0 ± 22.4 | – |" in sweep_markdown(table)
