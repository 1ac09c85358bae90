"""Text queries straight on the Gaussians of a splat field: no rendering at all.

Convention: each Gaussian's feature parameter is a tangent vector at the origin (what the splat
composites per pixel), so the traversal of `openhype.query.engine` runs on the Gaussians themselves: T points on
each Gaussian's geodesic, decoded once (`DecodedGaussians`), then any number of prompts are scored from that
with the same relevancy and aggregation as a rendered view. Relevancies are (M, N) for M prompts and N
Gaussians. `step` chooses one geodesic step instead of the aggregate, `span` = (first, last) aggregates
over those steps only: 1 is the finest (at the boundary), T the coarsest (next to the origin). The
selection normalises like the evaluation protocol: min-max over the Gaussians, x2 - 1, clipped to [0, 1],
kept when above the threshold.
"""

from __future__ import annotations

import dataclasses
import time

import torch

from openhype.core.errors import InputError
from openhype.core.memory_limits import ensure_available
from openhype.core.scaling import upper_half
from openhype.query.codebook import feature_codebook
from openhype.query.engine import DecodedGeodesics, QueryEngine


@dataclasses.dataclass
class DecodedGaussians:
    """The decoded geodesics of N Gaussians (a `DecodedGeodesics` of N x 1 "pixels"), the seconds it took and
    whether it came from the run's cache (`openhype.query.gaussian_path.cached_decoded_gaussians`)."""

    decoded: DecodedGeodesics
    seconds: float
    cached: bool = False

    @property
    def count(self) -> int:
        return self.decoded.height


def decode_gaussians(engine: QueryEngine, features: torch.Tensor) -> DecodedGaussians:
    """(N, D) tangent features -> their decoded geodesics: those of their codebook's centres (at most
    `query.codebook`, `openhype.query.codebook`), each Gaussian indexing its centre's."""
    if features.ndim != 2:
        raise InputError(f"Gaussian features must be (N, D), got {tuple(features.shape)}")
    started = time.perf_counter()
    config = engine.config
    decodes = min(len(features), config.codebook or len(features))
    ensure_available(
        decodes * config.steps * (2 * engine.autoencoder.spec.input_dim + 4 * len(config.canonical_phrases)),
        f"the decoded geodesics of {decodes:,} Gaussians", f"query.codebook (now {config.codebook})")
    codebook = feature_codebook(features.detach(), config.codebook)
    centres = engine.decode_view(codebook.centres[:, None, :])  # centres that agree to the quantum share one
    index = centres.index[codebook.index.to(centres.index.device).long()].to(torch.int32)
    decoded = DecodedGeodesics(len(features), 1, centres.decoded, centres.canonical, centres.timings, index)
    return DecodedGaussians(decoded, time.perf_counter() - started)


def check_step(step: int | None, steps: int) -> None:
    if step is not None and not 1 <= step <= steps:
        raise InputError(f"--step {step}: the geodesic has steps 1 (finest, at the boundary) .. {steps} (coarsest)")


@torch.no_grad()
def gaussian_relevancies(engine: QueryEngine, view: DecodedGaussians, prompts: list[str],
                         step: int | None = None, span: tuple[int, int] | None = None) -> torch.Tensor:
    """(M, N) relevancy of each prompt on each Gaussian: aggregated over the geodesic (the config's
    aggregation and negatives), over its steps `span` = (first, last) only, or at geodesic `step` (1 =
    finest)."""
    if not prompts or any(not p.strip() for p in prompts):
        raise InputError("prompts: an empty prompt")
    check_step(step, engine.config.steps)
    ensure_available(8 * len(prompts) * view.count,
                     f"the relevancies of {len(prompts)} prompts on {view.count:,} Gaussians", "the prompts' count")
    decoded = view.decoded
    if step is not None:
        # only that step is scored: relevancy at a step depends on nothing but the step (T times less work)
        per = engine.representative_step_relevancies(_steps(decoded, step, step), prompts)[:, 0, :]  # (K, M)
    elif span is None:
        per = engine.representative_relevancies(decoded, prompts)
    else:
        for end in span:
            check_step(end, engine.config.steps)
        per = engine.representative_relevancies(_steps(decoded, *span), prompts)
    return per.T.contiguous()[:, decoded.index.long()]  # spread once, straight into (M, N)


def _steps(decoded: DecodedGeodesics, first: int, last: int) -> DecodedGeodesics:
    """The geodesic steps first .. last (1 = finest) of a decoded view."""
    return DecodedGeodesics(decoded.height, decoded.width, decoded.decoded[:, first - 1:last],
                            decoded.canonical[:, first - 1:last], decoded.timings, decoded.index)


def normalised(relevancy: torch.Tensor) -> torch.Tensor:
    """The protocol's normalisation of one prompt's (N,) relevancy: min-max, x2 - 1, clip to [0, 1]."""
    return upper_half(relevancy.double())


def selected(relevancy: torch.Tensor, threshold: float) -> torch.Tensor:
    """(N,) bool: the Gaussians whose normalised relevancy is above `threshold`."""
    return normalised(relevancy) > threshold

