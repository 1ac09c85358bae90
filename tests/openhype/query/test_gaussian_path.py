"""The Gaussian query path (`query.path=gaussians`): the Gaussians decoded once and cached in the run,
relevancy scored per Gaussian and composited per view."""

import json

import numpy as np
import torch

from openhype.cli import main
from openhype.core.config_loader import load_config
from openhype.core.run_store import RunStore
from openhype.query.engine import engine_for
from openhype.query.gaussian_path import GaussianScorer, cached_decoded_gaussians
from openhype.studies.compare import compare_units

GAUSSIAN_PATH = ["--set", "query.path=gaussians"]


def test_eval_on_the_gaussian_path_names_it_and_caches_the_decode(run_copy):
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", *GAUSSIAN_PATH]) == 0
    store = RunStore(run_copy)
    first = json.loads(store.results_file("splat").read_text())
    assert "relevancy composited" in first["protocol"]["decoding"]
    assert first["timings"]["gaussian_decode_cached"] is False and first["timings"]["gaussians"] > 0
    assert all(0 <= p["iou"] <= 100 for p in first["prompts"])
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", *GAUSSIAN_PATH]) == 0
    second = json.loads(store.results_file("splat").read_text())
    assert second["timings"]["gaussian_decode_cached"] is True
    assert [p["iou"] for p in first["prompts"]] == [p["iou"] for p in second["prompts"]]  # the cache is exact


def test_the_cache_is_rebuilt_when_the_field_changes(run_copy):
    store, config = RunStore(run_copy), load_config(overrides=["query.path=gaussians"])
    engine = engine_for(store, config.query)
    cached_decoded_gaussians(store, "splat", store.load_field("splat"), engine)
    assert cached_decoded_gaussians(store, "splat", store.load_field("splat"), engine).cached
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "3", "--quiet", "--force"]) == 0
    store = RunStore(run_copy)
    again = cached_decoded_gaussians(store, "splat", store.load_field("splat"), engine)
    assert not again.cached and again.count == store.load_field("splat").num_gaussians


def test_a_composite_of_equal_relevancies_is_that_relevancy_everywhere(tiny_run):
    # r_i = c for every Gaussian and c at the origin behind them: sum_i w_i c + (1 - alpha) c = c at every pixel
    store = RunStore(tiny_run)
    field = store.load_field("splat")
    engine = engine_for(store, load_config().query)
    scorer = GaussianScorer(engine, field, cached_decoded_gaussians(store, "splat", field, engine))
    camera = store.scene().split("test")[0].camera
    maps = scorer.composite(camera, torch.full((2, field.num_gaussians), 0.3), torch.full((2,), 0.3))
    assert maps.shape == (2, camera.height, camera.width)
    np.testing.assert_allclose(maps.numpy(), 0.3, atol=1e-5)
    # and one Gaussian's relevancy shows exactly where it is composited
    per = torch.zeros(1, field.num_gaussians, 4)
    per[0, :, 2] = 1.0
    maps = scorer.composite(camera, per, torch.zeros(1, 4))
    _, alpha = field.composite_values(camera, torch.ones(field.num_gaussians, 1))
    np.testing.assert_allclose(maps[0, ..., 2].numpy(), alpha.numpy(), atol=1e-5)
    assert float(maps[0, ..., [0, 1, 3]].abs().max()) == 0.0


def test_query_on_the_gaussian_path_writes_its_picture(run_copy, tmp_path, capsys):
    out = tmp_path / "q.png"
    assert main(["query", str(run_copy), "red chair", "--view", "0", "--field", "splat", "--out", str(out),
                 *GAUSSIAN_PATH]) == 0
    assert out.exists() and "gaussian path" in capsys.readouterr().out
    assert main(["query", str(run_copy), "red chair", "--step", "1", "--field", "splat", "--out", str(out),
                 *GAUSSIAN_PATH]) == 0


def test_a_field_without_gaussians_has_no_gaussian_path(tiny_run, capsys):
    assert main(["eval", str(tiny_run), "--field", "nerf", "--quiet", *GAUSSIAN_PATH]) == 2
    assert "no Gaussians" in capsys.readouterr().err


def test_compare_offers_the_gaussian_path_row_for_fields_with_gaussians():
    units = compare_units(load_config(), ["splat", "nerf"], ["gaussian-path"], False, 384)
    names = [unit.name for unit in units]
    assert names == ["splat", "splat-gaussian-path", "nerf"]
    path_unit = units[1]
    assert path_unit.config.query.path == "gaussians" and path_unit.variant is None


def test_the_default_path_takes_the_gaussians_of_a_field_that_has_them(run_copy):
    store = RunStore(run_copy)
    for kind, expected in (("splat", "relevancy composited"), ("nerf", "each pixel")):
        assert main(["eval", str(run_copy), "--field", kind, "--quiet"]) == 0
        assert expected in json.loads(store.results_file(kind).read_text())["query"]
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--set", "query.path=pixels"]) == 0
    assert json.loads(store.results_file("splat").read_text())["query"] == "geodesic traversal of each pixel"
