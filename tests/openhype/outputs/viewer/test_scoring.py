"""What the viewer computes for a selection (`openhype.outputs.viewer.scoring`), without a browser."""

import numpy as np

from openhype.core.config_loader import load_config
from openhype.core.run_store import RunStore
from openhype.outputs.viewer.scoring import GaussianColourer, PromptEncoder, Selection
from openhype.outputs.viewer.splats import coloured
from openhype.query.composited import GaussianScorer
from openhype.query.engine import engine_for
from openhype.query.gaussians import decode_gaussians


def test_a_selection_colours_each_gaussian_by_its_representatives_relevancy(tiny_run):
    store = RunStore(tiny_run)
    field = store.load_field("splat")
    engine = engine_for(store, load_config(overrides=["query.codebook=8"]).query)
    gaussians = decode_gaussians(engine, field.lifted_features()[0])  # 8 representatives for every Gaussian
    rgbs = np.random.default_rng(0).random((gaussians.count, 3))
    colourer = GaussianColourer(PromptEncoder(engine), GaussianScorer(engine, field, gaussians), rgbs)
    # the expectation: the engine's own per-pixel maps of the decoded Gaussians (N x 1 "pixels"), which spread
    # by the index themselves, neither through the scorer nor through `DecodedGaussians.spread`
    every_step = engine.step_relevancies(gaussians.decoded, ["red chair"])[0, :, 0].numpy()  # (N, T)
    aggregated = engine.relevancies(gaussians.decoded, ["red chair"])[0, :, 0].numpy()  # (N,)
    for step, expected in ((None, aggregated), (3, every_step[:, 2])):
        colouring = colourer.colours(Selection("red chair", step, "both"))
        assert len(np.unique(colouring.relevancy)) > 1
        np.testing.assert_allclose(colouring.relevancy, expected, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(colouring.colours, coloured(rgbs, expected, "both"), atol=1e-6)
    for selection in (Selection("", None, "both"), Selection("red chair", None, "RGB")):
        colouring = colourer.colours(selection)
        assert colouring.relevancy is None
        np.testing.assert_array_equal(colouring.colours, coloured(rgbs, None, selection.show))
