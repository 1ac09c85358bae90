"""benchmarks.common: a run copied without its field, a run's figures, a command timed in its own process."""

import sys

from benchmarks.common import LEFT_OUT, cache_bytes, fresh_copy, measured_command, metrics_of


def test_a_fresh_copy_keeps_the_inputs_and_leaves_out_the_field_and_what_came_of_it(tmp_path):
    run = tmp_path / "run"
    for folder in ("scene", "preprocess/train", "autoencoder", "field/splat", "eval/splat", "cache"):
        (run / folder).mkdir(parents=True)
        (run / folder / "file").write_text(folder)
    (run / "scene" / "field").mkdir()  # a folder named like one left out, below the top: kept
    copy = fresh_copy(run, tmp_path / "copy")
    assert sorted(p.name for p in copy.iterdir()) == ["autoencoder", "preprocess", "scene"]
    assert (copy / "preprocess" / "train" / "file").read_text() == "preprocess/train"
    assert (copy / "scene" / "field").is_dir() and {"field", "eval", "cache"} <= set(LEFT_OUT)
    (copy / "scene" / "file").write_text("changed")
    assert fresh_copy(run, copy) == copy and (copy / "scene" / "file").read_text() == "changed"  # kept
    assert cache_bytes(run) == len("cache") and cache_bytes(copy) == 0


def test_metrics_are_nan_for_what_the_eval_did_not_score():
    results = {"summary": {"object": {"miou": 0.5}, "part": {"miou": 0.25}}, "psnr": 30.0,
               "3d": {"summary": {"object": {"miou": 0.75}}}}
    metrics = metrics_of(results)
    assert (metrics["object"], metrics["part"], metrics["3d object"], metrics["psnr"]) == (0.5, 0.25, 0.75, 30.0)
    assert metrics["3d part"] != metrics["3d part"] and metrics["walks"] != metrics["walks"]  # nan


def test_a_measured_command_gives_its_exit_time_peak_and_output():
    done = measured_command([sys.executable, "-c", "print('hello'); raise SystemExit(3)"], None)
    assert done["exit"] == 3 and "hello" in done["tail"] and "TIME" not in done["tail"]
    assert done["seconds"] >= 0 and done["peak_gib"] > 0
