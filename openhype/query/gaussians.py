"""The Gaussians of a splat field decoded and scored per Gaussian: no rendering at all.

Convention: each Gaussian's feature parameter is a tangent vector at the origin (what the splat
composites per pixel), so the traversal of `openhype.query.engine` runs on the Gaussians themselves: T points on
each Gaussian's geodesic, decoded once (`decode_gaussians`: those of its codebook centre, `openhype.query.codebook`)
and cached in the run (`cached_decoded_gaussians`), then any number of prompts are scored from that with the
same relevancy and aggregation as a rendered view. Scores are computed per decoded representative (K of them)
and spread to the N Gaussians by `DecodedGaussians.spread`, the one place a Gaussian meets its representative.
Relevancies are (M, N) for M prompts and N Gaussians. `step` chooses one geodesic step instead of the
aggregate, `span` = (first, last) aggregates over those steps only: 1 is the finest (at the boundary), T the
coarsest (next to the origin). The selection normalises like the evaluation protocol: min-max over the
Gaussians, x2 - 1, clipped to [0, 1], kept when above the threshold. What composites these scores into a
view's map (`query.path=gaussians`) is `openhype.query.composited`.
"""

from __future__ import annotations

import dataclasses
import time

import torch

from openhype.core.errors import InputError
from openhype.core.memory_limits import ensure_available
from openhype.core.run_store import RunStore, stamp_key
from openhype.core.scaling import upper_half
from openhype.query.codebook import feature_codebook
from openhype.query.engine import DecodedGeodesics, QueryEngine
from openhype.stages.lifting import gaussian_features
from representations.base import GaussianField


@dataclasses.dataclass
class DecodedGaussians:
    """The decoded geodesics of N Gaussians (a `DecodedGeodesics` of N x 1 "pixels": K representatives and the
    (N,) int32 index of each Gaussian's), the seconds it took and whether it came from the run's cache
    (`cached_decoded_gaussians`)."""

    decoded: DecodedGeodesics
    seconds: float
    cached: bool = False

    @property
    def count(self) -> int:
        return self.decoded.height

    def spread(self, values: torch.Tensor, dim: int = 0) -> torch.Tensor:
        """Values per representative (K along `dim`) -> per Gaussian (N along `dim`), each its representative's."""
        return torch.index_select(values, dim, self.decoded.index.long().to(values.device))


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


def cached_decoded_gaussians(store: RunStore, name: str, field: GaussianField, engine: QueryEngine,
                             write: bool = True) -> DecodedGaussians:
    """The decoded geodesics of field NAME's Gaussians (their `query.gaussian_features`,
    `openhype.stages.lifting.gaussian_features`): from the run's cache (`RunStore.decoded_gaussians`) when it was
    made from this field, auto-encoder and settings, else decoded now and (with `write`) cached; `seconds` is the
    decode's, or the load's. The cache holds the codebook's K x T x F float16 values (`query.codebook`: at most
    252 MB at 20 steps, F = 384, whatever the Gaussians' count) and an (N,) int32 index, memory-mapped when
    loaded."""
    config = engine.config
    source = config.gaussian_features
    features = gaussian_features(field, source, str(store.field_dir(name)))
    inputs = {"field": store.current_field_stamp(name).digest, "autoencoder": store.autoencoder_stamp().digest}
    settings = {"features": source, "steps": config.steps, "exact": config.exact, "quantum": config.quantum,
                "codebook": config.codebook,
                "canonical_phrases": list(config.canonical_phrases),
                "encoder": store.mask_data(splits=()).encoder_name}
    key = stamp_key(settings, inputs)
    started = time.perf_counter()
    cached = store.decoded_gaussians(name, source, key)
    if cached is not None and cached["index"].shape == (len(features),):
        device = engine.device
        decoded = DecodedGeodesics(len(features), 1, torch.from_numpy(cached["decoded"]).to(device),
                                   torch.from_numpy(cached["canonical"]).to(device),
                                   {"traversal_s": 0.0, "decoding_s": 0.0},
                                   torch.from_numpy(cached["index"]).to(device, torch.int32))
        return DecodedGaussians(decoded, time.perf_counter() - started, cached=True)
    gaussians = decode_gaussians(engine, features)
    if not write:
        return gaussians
    decoded = gaussians.decoded
    store.save_decoded_gaussians(name, source, key, inputs, {
        "decoded": decoded.decoded.cpu().numpy(), "canonical": decoded.canonical.cpu().numpy(),
        "index": decoded.index.cpu().numpy()})
    return gaussians


def check_step(step: int | None, steps: int) -> None:
    if step is not None and not 1 <= step <= steps:
        raise InputError(f"--step {step}: the geodesic has steps 1 (finest, at the boundary) .. {steps} (coarsest)")


@torch.no_grad()
def gaussian_relevancies(engine: QueryEngine, gaussians: DecodedGaussians, prompts: list[str],
                         step: int | None = None, span: tuple[int, int] | None = None) -> torch.Tensor:
    """(M, N) relevancy of each prompt on each Gaussian: aggregated over the geodesic (the config's
    aggregation and negatives), over its steps `span` = (first, last) only, or at geodesic `step` (1 =
    finest)."""
    if not prompts or any(not p.strip() for p in prompts):
        raise InputError("prompts: an empty prompt")
    check_step(step, engine.config.steps)
    ensure_available(8 * len(prompts) * gaussians.count,
                     f"the relevancies of {len(prompts)} prompts on {gaussians.count:,} Gaussians",
                     "the prompts' count")
    decoded = gaussians.decoded
    if step is not None:
        # only that step is scored: relevancy at a step depends on nothing but the step (T times less work)
        per = engine.representative_step_relevancies(_steps(decoded, step, step), prompts)[:, 0, :]  # (K, M)
    elif span is None:
        per = engine.representative_relevancies(decoded, prompts)
    else:
        for end in span:
            check_step(end, engine.config.steps)
        per = engine.representative_relevancies(_steps(decoded, *span), prompts)
    return gaussians.spread(per.T, dim=1)  # spread once, straight into (M, N)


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
