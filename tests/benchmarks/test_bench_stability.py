"""bench_stability: the demo's pipeline under threads, kernels and seeds, and where pairs of runs part."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks import bench_stability
from benchmarks.bench_stability import SEED_KEYS, parting, run_variant, variants
from benchmarks.common import AVX2_KERNELS

ROOT = Path(__file__).resolve().parents[2]


def test_the_groups_vary_one_thing_each_and_share_the_reference_run():
    runs = variants(["rounding", "sources", "seeds"], seeds=3)
    assert [name for name, (group, _, _) in runs.items() if group == "rounding"] == ["t1", "t1-avx2", "t2", "t2-avx2"]
    assert runs["t2-avx2"][1] == {"OMP_NUM_THREADS": "2", **AVX2_KERNELS} and runs["t2"][2] == {}
    for source, key in SEED_KEYS.items():  # a source alone: its seed changed, nothing else
        assert runs[f"{source}-seed-1"][1:] == ({"OMP_NUM_THREADS": "2"}, {key: "1"})
    assert runs["seed-2"][2] == {key: "2" for key in SEED_KEYS.values()} and "seed-0" not in runs


def test_parting_names_the_first_stage_past_the_threshold_and_counts_rows_that_differ():
    first = {"a": np.zeros(3), "b": np.zeros(3), "c": np.zeros((4, 2))}
    second = {"a": np.full(3, 1e-5), "b": np.array([0.0, 0.5, 0.0]), "c": np.zeros((5, 2))}
    cells, parted = parting(first, second)
    assert parted == "b" and cells[0].startswith("a 1e-05") and cells[2] == "c: 4 vs 5 rows"
    assert parting(first, first)[1] == "none"


def test_a_record_is_kept_for_its_own_scene_only(tmp_path, monkeypatch):
    demos = []

    def demo(command, **kwargs):  # what `openhype demo FOLDER` leaves: results of the scene FOLDER/scene links to
        folder = Path(command[command.index("demo") + 1])
        demos.append((folder / "scene").resolve().name)
        results = folder / "run" / "eval" / "splat" / "results.json"
        results.parent.mkdir(parents=True, exist_ok=True)
        results.write_text(json.dumps({"summary": {"object": {"miou": 50.0}, "part": {"miou": 20.0}}, "psnr": 30.0}))
        return subprocess.CompletedProcess(command, 0, "", "")

    monkeypatch.setattr(bench_stability.subprocess, "run", demo)
    first, second = tmp_path / "first", tmp_path / "second"
    for scene in (first, second):
        scene.mkdir()
    for scene in (first, first, second):
        run_variant(tmp_path / "out", scene, "t1", {"OMP_NUM_THREADS": "1"}, {}, [])
    assert demos == ["first", "second"]  # kept for its scene, made again (of the new one) for another


def test_bad_groups_and_seeds_are_one_line_and_exit_2(tmp_path):
    for args, expected in [(["--groups", "rounding,typo"], "unknown typo"), (["--seeds", "1"], "at least 2")]:
        done = subprocess.run([sys.executable, "-m", "benchmarks.bench_stability", str(tmp_path / "out"), *args],
                              cwd=ROOT, capture_output=True, text=True)
        assert done.returncode == 2 and expected in done.stderr and done.stderr.count("\n") == 1, done.stderr
        assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_the_rounding_group_runs_the_demo_four_times_and_prints_where_they_part(tiny_scene, tmp_path):
    quick = ["--set", "train.steps=2", "--set", "autoencoder.epochs=3"]
    command = [sys.executable, "-m", "benchmarks.bench_stability", str(tmp_path / "out"), "--scene", str(tiny_scene),
               "--groups", "rounding", *quick]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "rounding      4" in done.stdout and done.stdout.count(" vs ") == 6
    assert "t1 vs t2: first parts at" in done.stdout and "crop features" in done.stdout
    # a second run keeps the four records and trains nothing
    again = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    assert again.returncode == 0 and "openhype demo" not in again.stdout
