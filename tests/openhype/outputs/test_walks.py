"""The hierarchy of a point of interest (`openhype.outputs.walks`) and `openhype query --pixel`."""

import re

import pytest
import torch

from hyperbolic import lorentz
from openhype.cli import main
from openhype.core.config_loader import load_config
from openhype.core.run_store import RunStore
from openhype.outputs.walks import HierarchyStep, chain, lines, scene_phrases, split_phrases, walk
from openhype.query.engine import engine_for


def test_the_phrases_are_every_label_of_the_synthetic_scene_then_the_typed_ones_once(tiny_run):
    scene = RunStore(tiny_run).scene()
    labels = [o.label for o in scene.synthetic.objects] + [p.label for p in scene.synthetic.parts]
    phrases = scene_phrases(scene, ["red chair", " a lamp ", ""])
    assert set(phrases) == set(labels) | {"a lamp"} and len(phrases) == len(set(phrases))
    assert phrases[-1] == "a lamp"
    assert scene_phrases(None, ["a", "b", "a"]) == ["a", "b"]
    assert split_phrases(" seat, backrest;; legs ,") == ["seat", "backrest", "legs"]


def test_walk_scores_every_step_of_the_geodesic_fine_to_coarse(tiny_run):
    store = RunStore(tiny_run)
    engine = engine_for(store, load_config().query)
    tangent = torch.randn(store.autoencoder().spec.latent_dim, generator=torch.Generator().manual_seed(0))
    phrases = ["red chair", "table", "floor", "legs of the table"]
    steps = walk(engine, tangent, phrases, top=2)
    assert [s.step for s in steps] == list(range(1, engine.config.steps + 1))
    radii = [s.radius for s in steps]
    assert radii[0] == pytest.approx(lorentz.BOUNDARY_RADIUS, abs=1e-3) and radii == sorted(radii, reverse=True)
    expected = engine.step_relevancies(engine.decode_view(tangent[None, None]), phrases)[:, 0, 0, :]  # (M, T)
    for step in steps:
        assert len(step.top) == 2 and step.top[0][1] >= step.top[1][1]
        best = int(expected[:, step.step - 1].argmax())
        assert step.top[0] == (phrases[best], pytest.approx(float(expected[best, step.step - 1]), abs=1e-6))
    assert len(lines(steps)) == len(steps)


def test_chain_folds_runs_of_the_same_best_phrase():
    steps = [HierarchyStep(i, 10.0 - i, ((name, 0.9),)) for i, name in
             enumerate(["leg", "leg", "chair", "chair", "chair", "room"], start=1)]
    assert chain(steps) == "leg (1-2) -> chair (3-5) -> room (6)"


def test_query_pixel_prints_each_step_its_radius_and_best_phrases(tiny_run, capsys):
    assert main(["query", str(tiny_run), "red chair", "--pixel", "24,18", "--view", "1", "--field", "splat",
                 "--phrases", "a lamp, the wall"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "pixel (24, 18) of test view 1" in out[0]
    rows = [line for line in out if line.strip().startswith("step ")]
    assert len(rows) == load_config().query.steps
    radii = [float(re.search(r"r=\s*([0-9.]+)", row).group(1)) for row in rows]
    assert radii == sorted(radii, reverse=True) and radii[0] == pytest.approx(lorentz.BOUNDARY_RADIUS, abs=0.01)
    assert all(re.search(r"\D \d\.\d{3}( \||$)", row) for row in rows)  # phrase, then its relevancy
    assert any(line.strip().startswith("fine -> coarse:") for line in out)
    assert any(line.strip().startswith("ground truth:") for line in out)
    assert main(["query", str(tiny_run), "red chair", "--pixel", "3,2", "--field", "nerf"]) == 0


@pytest.mark.parametrize("extra, message", [
    (["--pixel", "48,10"], "columns 0..47"),
    (["--pixel", "4"], "expected X,Y"),
    (["--pixel", "1,1", "--step", "2"], "--pixel"),
    (["--phrases", "seat"], "--phrases goes with --pixel"),
    (["--pixel", "1,1", "--view", "9"], "--view 9"),
])
def test_bad_pixel_queries_exit_2_with_one_line(tiny_run, capsys, extra, message):
    assert main(["query", str(tiny_run), "red chair", *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
