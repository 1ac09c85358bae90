"""The Gaussian query path (`openhype.query.composited`, `query.path=gaussians`): relevancy scored per decoded
Gaussian and composited per view."""

import io
import json

import numpy as np
import pytest
import torch
from PIL import Image

from openhype.cli import main
from openhype.core import memory_limits
from openhype.core.config_loader import load_config
from openhype.core.errors import EXIT_OUT_OF_MEMORY
from openhype.core.run_store import RunStore
from openhype.query import composited
from openhype.query.composited import GaussianScorer
from openhype.query.engine import engine_for
from openhype.query.gaussians import cached_decoded_gaussians
from openhype.studies.compare import compare_units

GAUSSIAN_PATH = ["--set", "query.path=gaussians"]


def test_eval_on_the_gaussian_path_names_it_and_caches_the_decode(run_copy):
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", *GAUSSIAN_PATH]) == 0
    store = RunStore(run_copy)
    first = json.loads(store.results_file("splat").read_text())
    assert "relevancy composited" in first["protocol"]["decoding"]
    assert first["timings"]["gaussian_decode_cached"] is False and first["timings"]["gaussians"] > 0
    # the first prompts of test view 1 scored again on the map made from its pieces (`expected_picture`)
    from openhype.core.labels.types import boxes_of
    from openhype.outputs.evaluation import native_views
    from openhype.outputs.protocol import Protocol, score_map

    view = native_views(store.scene())[1]
    protocol = Protocol.for_width(view.size[1], load_config(overrides=["query.path=gaussians"]).query)
    stored = {(p["prompt"], p["view"]): p["iou"] for p in first["prompts"]}
    for prompt in view.prompts[:4]:
        _, relevancy = expected_picture(run_copy, prompt.prompt, 1)
        assert relevancy.shape == view.size
        iou, _ = score_map(relevancy, prompt.mask, boxes_of(prompt), protocol)
        assert stored[(prompt.prompt, view.frame.name)] == pytest.approx(iou, abs=1e-6), prompt.prompt
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", *GAUSSIAN_PATH]) == 0
    second = json.loads(store.results_file("splat").read_text())
    assert second["timings"]["gaussian_decode_cached"] is True
    assert [p["iou"] for p in first["prompts"]] == [p["iou"] for p in second["prompts"]]  # the cache is exact


def test_a_composite_of_equal_relevancies_is_that_relevancy_everywhere(tiny_run):
    # r_i = c for every Gaussian and c at the origin behind them: sum_i w_i c + (1 - alpha) c = c at every pixel
    store = RunStore(tiny_run)
    field = store.load_field("splat")
    engine = engine_for(store, load_config().query)
    scorer = GaussianScorer(engine, field, cached_decoded_gaussians(store, "splat", field, engine))
    representatives = scorer.gaussians.decoded.representatives
    camera = store.scene().split("test")[0].camera
    maps = scorer.composite(camera, torch.full((2, representatives), 0.3), torch.full((2,), 0.3))
    assert maps.shape == (2, camera.height, camera.width)
    np.testing.assert_allclose(maps.numpy(), 0.3, atol=1e-5)
    # and one Gaussian's relevancy shows exactly where it is composited
    per = torch.zeros(1, representatives, 4)
    per[0, :, 2] = 1.0
    maps = scorer.composite(camera, per, torch.zeros(1, 4))
    _, alpha = field.composite_values(camera, torch.ones(field.num_gaussians, 1))
    np.testing.assert_allclose(maps[0, ..., 2].numpy(), alpha.numpy(), atol=1e-5)
    assert float(maps[0, ..., [0, 1, 3]].abs().max()) == 0.0


def test_a_composite_in_groups_of_channels_is_the_composite_in_one_pass(tiny_run):
    store = RunStore(tiny_run)
    field = store.load_field("splat")
    engine = engine_for(store, load_config().query)
    scorer = GaussianScorer(engine, field, cached_decoded_gaussians(store, "splat", field, engine))
    camera = store.scene().split("test")[1].camera
    per = torch.rand(3, scorer.gaussians.decoded.representatives, 4, generator=torch.Generator().manual_seed(0))
    origin = torch.rand(3, 4)
    assert scorer.plan(camera, 3, 4, 4) == (3, scorer.plan(camera, 3, 4, 4)[1])
    assert scorer.plan(camera, 3, 4, 4)[1] >= 12  # the tiny run fits in one pass under the default budget
    whole = scorer.composite(camera, per, origin)
    for at_once in (5, 3, 1):  # 12 channels: groups of 5, 5 and 2 (across prompts), of one prompt, one channel
        assert torch.equal(scorer.composite(camera, per, origin, at_once), whole), at_once


def test_the_working_memory_is_what_the_scene_needs_capped_by_the_budget(run_copy, monkeypatch):
    # query.memory_mb bounds the Gaussian path's working memory; a small scene asks only for what it needs
    store = RunStore(run_copy)
    field = store.load_field("splat")
    camera = store.scene().split("test")[0].camera
    asked = []

    def granted(wanted, smallest, what, bound):
        asked.append((wanted, smallest))
        return wanted

    monkeypatch.setattr(composited, "granted", granted)
    plans = {}
    for budget in (2048, 100000000):
        engine = engine_for(store, load_config(overrides=[f"query.memory_mb={budget}"]).query)
        scorer = GaussianScorer(engine, field, cached_decoded_gaussians(store, "splat", field, engine))
        plans[budget] = scorer.plan(camera, 5, 20, 21)
    pixels, count = camera.height * camera.width, field.num_gaussians
    per_map, per_channel = 4 * (pixels + scorer.gaussians.decoded.representatives), 8 * (count + pixels)
    need = 5 * (21 * per_map + 20 * per_channel)  # 5 prompts: 21 maps each (per step and aggregated), 20 at once
    assert asked == [(need, 21 * per_map + per_channel)] * 2 and need < 2048 * 2**20
    assert plans[2048] == plans[100000000] == (5, (need - 5 * 21 * per_map) // per_channel)
    # a budget below the need: groups within it (one prompt at a time here), never under one prompt and one channel
    asked.clear()
    engine = engine_for(store, load_config(overrides=["query.memory_mb=16"]).query)
    scorer = GaussianScorer(engine, field, cached_decoded_gaussians(store, "splat", field, engine))
    group, at_once = scorer.plan(camera, 200, 20, 21)
    assert asked[0][0] == 16 * 2**20 and group == 16 * 2**20 // (21 * per_map + 20 * per_channel)
    assert group * 21 * per_map + at_once * per_channel <= 16 * 2**20


def eval_prompts(run) -> list[dict]:
    assert main(["eval", str(run), "--field", "splat", "--quiet", *GAUSSIAN_PATH]) == 0
    return json.loads(RunStore(run).results_file("splat").read_text())["prompts"]


def test_with_1_gib_available_eval_and_query_run_in_smaller_groups_and_give_the_same_numbers(run_copy, monkeypatch,
                                                                                          tmp_path):
    def query(name: str) -> bytes:
        assert main(["query", str(run_copy), "red chair", "--view", "1", "--field", "splat", "--out",
                     str(tmp_path / name), *GAUSSIAN_PATH]) == 0
        return (tmp_path / name).read_bytes()

    asked, plans = [], []
    ask, plan = composited.granted, GaussianScorer.plan

    def granted(*args):
        asked.append(args[:2])  # (wanted, smallest)
        return ask(*args)

    def planned(self, *args):
        plans.append(plan(self, *args))
        return plans[-1]

    monkeypatch.setattr(composited, "granted", granted)
    monkeypatch.setattr(GaussianScorer, "plan", planned)
    plenty, picture = eval_prompts(run_copy), query("plenty.png")
    (wanted, smallest), whole = asked[0], plans[0]  # the first view: all its prompts and channels at once
    assert whole[0] >= 3 and wanted < 2048 * 2**20  # what the scene needs, not the budget
    # 1 GiB left, less than the budget (2 GiB): the scene's need is asked, the groups stay whole
    monkeypatch.setattr(memory_limits, "available_bytes", lambda: 2**30)
    plans.clear()
    assert eval_prompts(run_copy) == plenty and plans[0] == whole
    assert query("1gib.png") == picture
    # a third of the view's need granted: smaller groups of prompts and of channels, the same numbers (to the
    # rounding of the composite's parallel sums, which on several threads follow the group's width)
    monkeypatch.setattr(memory_limits, "available_bytes", lambda: 2 * max(smallest, wanted // 3))
    plans.clear()
    smaller = eval_prompts(run_copy)
    assert [(p["prompt"], p["view"]) for p in smaller] == [(p["prompt"], p["view"]) for p in plenty]
    assert max(abs(a["iou"] - b["iou"]) for a, b in zip(smaller, plenty)) < 0.1  # IoU points
    assert plans[0][0] < whole[0] and plans[0][1] < whole[1]
    little, whole_picture = (np.asarray(Image.open(io.BytesIO(png)), dtype=np.int16)
                             for png in (query("little.png"), picture))
    assert np.abs(little - whole_picture).mean() < 0.05  # of 255 levels


def test_below_the_smallest_group_eval_and_query_refuse_in_one_line_exit_3(run_copy, monkeypatch, capsys, tmp_path):
    eval_prompts(run_copy)  # the decode cached: what refuses is the working memory
    results = RunStore(run_copy).results_file("splat")
    before = results.read_bytes()
    store = RunStore(run_copy)
    camera = store.scene().split("test")[0].camera
    channel = 8 * (store.load_field("splat").num_gaussians + camera.height * camera.width)
    monkeypatch.setattr(memory_limits, "available_bytes", lambda: channel)  # one channel, no room for its maps
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", *GAUSSIAN_PATH]) == EXIT_OUT_OF_MEMORY
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "out of memory: the Gaussian path's working memory" in err
    assert "(its smallest group) needs" in err and "query.memory_mb (now 2048)" in err and "Traceback" not in err
    assert results.read_bytes() == before
    out = tmp_path / "q.png"
    assert main(["query", str(run_copy), "red chair", "--view", "1", "--field", "splat", "--out", str(out),
                 *GAUSSIAN_PATH]) == EXIT_OUT_OF_MEMORY
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "the Gaussian path's working memory" in err and not out.exists()


def expected_picture(run, prompt: str, view: int) -> tuple[np.ndarray, np.ndarray]:
    """The render and the relevancy map of test view `view` on the Gaussian path, made from the pieces: each
    Gaussian's aggregated relevancy (`gaussian_relevancies`) composited by the rasteriser, and the origin's
    relevancy behind them."""
    from openhype.query.gaussians import decode_gaussians, gaussian_relevancies

    store = RunStore(run)
    engine = engine_for(store, load_config(overrides=["query.path=gaussians"]).query)
    field = store.load_field("splat")
    camera = store.scene().split("test")[view].camera
    features = field.lifted_features()[0]
    per = gaussian_relevancies(engine, decode_gaussians(engine, features), [prompt])[0]
    origin = engine.relevancy(engine.decode_view(torch.zeros(1, 1, features.shape[1])), prompt)[0, 0]
    image, alpha = field.composite_values(camera, per[:, None].float())
    relevancy = (image[..., 0] + (1 - alpha) * origin).numpy()
    with torch.no_grad():
        rgb = field.render(camera).rgb.clamp(0, 1).numpy()
    return rgb, relevancy


def test_query_on_the_gaussian_path_writes_its_picture(run_copy, tmp_path, capsys):
    from PIL import Image

    from openhype.outputs.pictures import heat

    out = tmp_path / "q.png"
    assert main(["query", str(run_copy), "red chair", "--view", "1", "--field", "splat", "--out", str(out),
                 *GAUSSIAN_PATH]) == 0
    assert "gaussian path" in capsys.readouterr().out
    picture = np.asarray(Image.open(out).convert("RGB")).astype(np.float64) / 255
    rgb, relevancy = expected_picture(run_copy, "red chair", 1)
    height, width = rgb.shape[:2]
    assert picture.shape == (height, 3 * width + 4, 3)  # render | relevancy over it | the mask, 2-pixel gaps
    np.testing.assert_allclose(picture[:, :width], rgb, atol=1 / 255 + 1e-6)
    overlay = picture[:, width + 2:2 * width + 2]
    np.testing.assert_allclose(overlay, 0.4 * rgb + 0.6 * heat(relevancy), atol=2 / 255)
    assert relevancy.max() - relevancy.min() > 1e-3  # the map shows something
    # the same prompt at geodesic step 1 is another map
    step = tmp_path / "step.png"
    assert main(["query", str(run_copy), "red chair", "--view", "1", "--step", "1", "--field", "splat", "--out",
                 str(step), *GAUSSIAN_PATH]) == 0
    assert not np.array_equal(np.asarray(Image.open(step)), np.asarray(Image.open(out)))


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


@pytest.mark.slow
def test_the_gaussian_path_scores_within_two_points_of_the_exact_path(trained_run_copy):
    # measured on the trained run (AMD EPYC; 2 threads, 1 thread): object mIoU 20.0, 20.3 against 20.2, 19.8 exact;
    # part 12.4, 11.9 against 12.6, 11.7. The margin is two points (the demo's spread over seeds is about 1.4)
    summaries = {}
    for path in ("pixels", "gaussians"):
        assert main(["eval", str(trained_run_copy), "--field", "splat", "--quiet", "--set", f"query.path={path}"]) == 0
        summaries[path] = json.loads((trained_run_copy / "eval" / "splat" / "results.json").read_text())["summary"]
    for kind in ("object", "part"):
        assert abs(summaries["gaussians"][kind]["miou"] - summaries["pixels"][kind]["miou"]) <= 2.0, summaries
