"""What the viewer computes for a selection: Gaussian colours, and the map of the current view.

Convention: a `Selection` is what the GUI asks for: a prompt (empty: no relevancy), one geodesic step
(1 = finest, at the boundary .. T = coarsest, next to the origin) or None for the aggregate over all
steps, and a `Show` mode (`splats.SHOW_MODES`). The Gaussians are decoded once (from the run's cache:
`openhype.query.gaussians.cached_decoded_gaussians`); a selection is then scored once on their representatives
by the query's `GaussianScorer` (`openhype.query.composited`) and the Gaussians recoloured from it
(`GaussianColourer.colours`, timed). A browser view is rendered by the field and, on the pixel path,
decoded once per camera (`render_view`, slow: seconds on a CPU); any selection is then scored on that cache
(`view_relevancy`). On the Gaussian path (`query.path=gaussians`) nothing is decoded per view: the map is
the composite of the same scorer's relevancies. Relevancy maps are (H, W), pictures (H, W, 3) float in [0, 1].
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import torch

from openhype.outputs.viewer.splats import coloured
from openhype.query.composited import GaussianScorer
from openhype.query.engine import DecodedGeodesics, QueryEngine
from representations.base import Camera, SceneField


@dataclasses.dataclass(frozen=True)
class Selection:
    prompt: str
    step: int | None  # None: the aggregate over every step
    show: str
    segments: int | None = None  # a level of `openhype segment`'s tree: the Gaussians coloured by segment

    def describe(self, steps: int) -> str:
        return "aggregate" if self.step is None else f"step {self.step}/{steps}"


class PromptEncoder:
    """Embeds prompts once, from any thread (the text encoder itself is not thread-safe)."""

    def __init__(self, engine: QueryEngine):
        self.engine = engine
        self._lock = threading.Lock()

    def prepare(self, *prompts: str) -> None:
        with self._lock:
            self.engine.text_features(list(prompts))


@dataclasses.dataclass
class Colouring:
    """Colours of the Gaussians for one selection: colours (N, 3), relevancy (N,) or None, and seconds
    spent scoring and colouring."""

    colours: np.ndarray
    relevancy: np.ndarray | None
    relevancy_s: float
    colour_s: float


class GaussianColourer:
    """The Gaussians' colours for any selection: their RGB colours (N, 3), or those tinted by the selection's
    relevancy, scored by the query's `GaussianScorer` (each selection once, shared with the map of the Gaussian
    path), or the colours of a segment level."""

    def __init__(self, encoder: PromptEncoder, scorer: GaussianScorer, rgbs: np.ndarray,
                 segment_levels: list[np.ndarray] | None = None):
        self.encoder, self.scorer, self.rgbs = encoder, scorer, rgbs
        self.segment_levels = segment_levels

    def colours(self, selection: Selection) -> Colouring:
        started = time.perf_counter()
        if selection.segments is not None and self.segment_levels is not None:
            from openhype.outputs.pictures import segment_colours

            return Colouring(segment_colours(self.segment_levels[selection.segments]), None, 0.0,
                             time.perf_counter() - started)
        relevancy = None
        if selection.prompt.strip() and selection.show != "RGB":
            self.encoder.prepare(selection.prompt)
            per, _ = self.scorer.representative_relevancy(selection.prompt, selection.step)
            relevancy = self.scorer.gaussians.spread(per).cpu().numpy()
        scored = time.perf_counter()
        colours = coloured(self.rgbs, relevancy, selection.show)
        return Colouring(colours, relevancy, scored - started, time.perf_counter() - scored)


@dataclasses.dataclass
class BrowserRender:
    """One browser view rendered (and decoded on the pixel path): its camera, rgb (H, W, 3) in [0, 1],
    tangent (H, W, D), depth (H, W), the decoded geodesics (None on the Gaussian path) and the seconds of
    rendering and decoding."""

    camera: Camera
    rgb: np.ndarray
    tangent: torch.Tensor
    depth: torch.Tensor
    decoded: DecodedGeodesics | None
    render_s: float
    decode_s: float


@torch.no_grad()
def render_view(field: SceneField, engine: QueryEngine, camera: Camera, decode: bool = True) -> BrowserRender:
    started = time.perf_counter()
    out = field.render(camera)
    rendered = time.perf_counter()
    decoded = engine.decode_view(out.feature) if decode else None
    return BrowserRender(camera, out.rgb.clamp(0, 1).cpu().numpy(), out.feature.cpu(), out.depth.cpu(), decoded,
                         rendered - started, time.perf_counter() - rendered)


@torch.no_grad()
def view_relevancy(encoder: PromptEncoder, view: BrowserRender, selection: Selection,
                   scorer: GaussianScorer | None = None) -> np.ndarray | None:
    """(H, W) relevancy of the selection on a rendered view (None without a prompt): from its decoded pixels,
    or, with `scorer` (the Gaussian path), the composite of the Gaussians' relevancies at its camera."""
    if not selection.prompt.strip():
        return None
    encoder.prepare(selection.prompt)
    if scorer is not None:
        return scorer.view(view.camera).relevancy(selection.prompt, selection.step).cpu().numpy()
    engine = encoder.engine
    if selection.step is None:
        return engine.relevancies(view.decoded, [selection.prompt])[0].cpu().numpy()
    return engine.step_relevancies(view.decoded, [selection.prompt])[0, ..., selection.step - 1].cpu().numpy()
