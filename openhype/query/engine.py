"""Open-vocabulary queries by geodesic traversal of a rendered hyperbolic feature map.

Convention: a view's feature map is `(H, W, D)` tangent vectors at the origin (what a field renders).
Traversal maps each pixel to the hyperboloid and samples `steps` points on the geodesic from its
boundary point toward the origin, boundary (finest level) first (`hyperbolic.lorentz.geodesic_to_origin`).
Each sample is decoded to a unit language feature. Relevancy of a prompt at a step is the authors':
min over canonical phrases j of softmax(temperature * [s_prompt, s_j])[prompt], with s the cosine
similarities; the steps are then aggregated per pixel (softmax-weighted by default). `query.negatives`
chooses where the canonical phrases enter (the paper's negative-prompt table): at every step (stepwise,
the default), once after aggregating the prompt's and each phrase's similarities over the steps
(aggregated), or not at all (none: the aggregated similarity itself).

The decoded features of a view and their canonical-phrase similarities do not depend on the prompt: a
`DecodedGeodesics` holds them, so every prompt of a view costs one matrix-vector product. Each distinct feature
is traversed and decoded once: pixels whose tangent vectors agree to `query.quantum` (a grid in tangent
units, so the error of a coordinate is at most half of it) share one representative, and every score is
computed per representative and spread back to the pixels (`query.exact` decodes every pixel on its
own). A piecewise constant map (the 2D baseline, a field whose regions agree) costs a few decodes;
a noisy map costs as much as the exact path. Everything runs on the engine's device (`query.device`);
results come back on that device.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import torch

from hyperbolic import lorentz
from hyperbolic.autoencoder import HyperbolicAutoencoder
from openhype.core.config import QueryConfig
from openhype.core.device import resolve_device
from openhype.core.errors import InputError
from openhype.core.run_store import RunStore
from representations.base import Camera, SceneField

_CPU_SIMILARITY_ROWS = 2048  # rows of decoded features converted to float32 at a time on the CPU
_SIMILARITY_ROWS = 65536  # ... and on a GPU, where fewer, larger products are faster
# geodesic samples sent through the decoder at a time on the CPU, so its (rows, 512) activations stay in
# cache. Measured on the demo run (one 192x144 view, 20 steps, 2 threads): 5.2 s in blocks of 2048 rows
# against 8.2 s in one pass of 65k rows; the same numbers either way (the layers act row by row).
_CPU_DECODE_ROWS = 2048


def _softmax_weighted(relevancy: torch.Tensor) -> torch.Tensor:
    return (torch.softmax(relevancy, dim=-1) * relevancy).sum(-1)


# name -> (..., T) -> (...); open: add an entry to add an aggregation.
AGGREGATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "softmax": _softmax_weighted,
    "max": lambda relevancy: relevancy.max(dim=-1).values,
    "mean": lambda relevancy: relevancy.mean(dim=-1),
    "sum": lambda relevancy: relevancy.sum(dim=-1),
}


def aggregate(relevancy: torch.Tensor, name: str) -> torch.Tensor:
    """(..., T) per-step relevancy -> (...)."""
    if name not in AGGREGATIONS:
        raise InputError(f"query.aggregation: unknown {name!r} (choose {', '.join(AGGREGATIONS)})")
    return AGGREGATIONS[name](relevancy)


@dataclasses.dataclass
class DecodedGeodesics:
    """The prompt-independent part of a view's query.

    decoded: (K, T, F) float16 unit features along the geodesic of each of K representatives;
    canonical: (K, T, J) float32 cosine similarity of each step to each canonical phrase;
    index: (H*W,) long, the representative of each pixel (K = H*W and the identity when decoded exactly);
    timings: seconds of traversal and decoding.
    """

    height: int
    width: int
    decoded: torch.Tensor
    canonical: torch.Tensor
    timings: dict[str, float]
    index: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.index is None:
            self.index = torch.arange(self.height * self.width, device=self.decoded.device)

    @property
    def canonical_max(self) -> torch.Tensor:
        """(K, T) the largest canonical-phrase similarity of each step."""
        return self.canonical.max(dim=-1).values

    @property
    def representatives(self) -> int:
        return self.decoded.shape[0]


class QueryEngine:
    """Traversal, decoding and relevancy for one auto-encoder and one text encoder."""

    def __init__(self, autoencoder: HyperbolicAutoencoder, encode_text: Callable[[list[str]], np.ndarray],
                 config: QueryConfig, device: torch.device | str = "cpu"):
        self.device = torch.device(device)
        self.autoencoder = autoencoder.to(self.device).eval()
        self.encode_text = encode_text
        self.config = config
        self._text_cache: dict[str, torch.Tensor] = {}
        self._canonical = self.text_features(list(config.canonical_phrases))  # (J, F)

    def text_features(self, prompts: list[str]) -> torch.Tensor:
        """(M, F) unit text features, each prompt embedded once."""
        missing = [p for p in prompts if p not in self._text_cache]
        if missing:
            features = torch.as_tensor(np.asarray(self.encode_text(missing)), dtype=torch.float32, device=self.device)
            for prompt, feature in zip(missing, torch.nn.functional.normalize(features, dim=-1)):
                self._text_cache[prompt] = feature
        return torch.stack([self._text_cache[p] for p in prompts])

    @torch.no_grad()
    def decode_view(self, tangent_map: torch.Tensor) -> DecodedGeodesics:
        """(H, W, D) tangent map -> DecodedGeodesics (traversal and decoding in batches of pixels)."""
        if tangent_map.ndim != 3:
            raise InputError(f"feature map must be (H, W, D), got {tuple(tangent_map.shape)}")
        if not torch.isfinite(tangent_map).all():
            raise InputError("feature map contains NaN or infinite values")
        height, width, _ = tangent_map.shape
        flat = tangent_map.reshape(height * width, -1).float().to(self.device)
        index = None
        if not self.config.exact:
            # one representative per grid cell of side `quantum`: its pixels' mean (exact where they agree)
            cells, index = torch.unique(torch.round(flat / self.config.quantum).long(), dim=0, return_inverse=True)
            counts = torch.bincount(index, minlength=len(cells)).unsqueeze(-1).float()
            flat = torch.zeros(len(cells), flat.shape[1], device=flat.device).index_add_(0, index, flat) / counts
        curvature = self.autoencoder.curvature
        steps = self.config.steps
        batch = max(1, self.config.decode_batch // steps)
        # whole geodesics per block, so each block is (pixels, T, F)
        block = max(1, _CPU_DECODE_ROWS // steps) if self.device.type == "cpu" else batch
        feature_width = self.autoencoder.spec.input_dim
        # written in place: concatenating the blocks cost a second copy of the (K, T, F) features
        decoded = torch.empty(len(flat), steps, feature_width, dtype=torch.float16, device=flat.device)
        canonical = torch.empty(len(flat), steps, len(self._canonical), device=flat.device)
        traversal_s = decoding_s = 0.0
        for start in range(0, len(flat), batch):
            started = time.perf_counter()
            points = lorentz.geodesic_to_origin(lorentz.expmap0(flat[start:start + batch], c=curvature), steps,
                                                c=curvature)  # (P, T, D)
            traversal_s += time.perf_counter() - started
            started = time.perf_counter()
            for offset in range(0, len(points), block):
                features = self.autoencoder.decode(points[offset:offset + block])  # (B, T, F)
                at = slice(start + offset, start + offset + len(features))
                torch.matmul(features, self._canonical.T, out=canonical[at])
                decoded[at].copy_(features)
            decoding_s += time.perf_counter() - started
        return DecodedGeodesics(height, width, decoded, canonical,
                                {"traversal_s": traversal_s, "decoding_s": decoding_s}, index)

    @torch.no_grad()
    def language_view(self, feature_map: torch.Tensor) -> DecodedGeodesics:
        """(H, W, F) features already in the encoder's space (a field trained on `train.target=clip`) ->
        a DecodedGeodesics of one step: no traversal, no decoding."""
        if feature_map.ndim != 3 or feature_map.shape[-1] != self._canonical.shape[-1]:
            raise InputError(f"feature map must be (H, W, {self._canonical.shape[-1]}), got {tuple(feature_map.shape)}")
        height, width, _ = feature_map.shape
        features = torch.nn.functional.normalize(feature_map.reshape(height * width, 1, -1).float().to(self.device),
                                                 dim=-1)
        return DecodedGeodesics(height, width, features.half(), features @ self._canonical.T,
                                {"traversal_s": 0.0, "decoding_s": 0.0})

    def view(self, feature_map: torch.Tensor, language: bool = False) -> DecodedGeodesics:
        """`language_view` for language features, else `decode_view` (hyperbolic tangent features)."""
        return self.language_view(feature_map) if language else self.decode_view(feature_map)

    @torch.no_grad()
    def similarities(self, view: DecodedGeodesics, prompts: list[str]) -> torch.Tensor:
        """(K, T, M) cosine similarity of every representative's steps to each of M prompts: one pass over
        the view's decoded features serves every prompt (converting them from float16 dominates)."""
        texts = self.text_features(prompts)  # (M, F)
        flat = view.decoded.reshape(-1, view.decoded.shape[-1])  # (K*T, F)
        similarity = torch.empty(flat.shape[0], len(prompts), dtype=torch.float32, device=flat.device)
        # On the CPU the float32 copy of a chunk is reused and small enough to stay in cache: measured 0.4 s
        # instead of 2.4 s for 115k Gaussians x 20 steps x 384 (1 thread); the same numbers either way.
        rows = _CPU_SIMILARITY_ROWS if flat.device.type == "cpu" else _SIMILARITY_ROWS
        buffer = torch.empty(min(rows, flat.shape[0]), flat.shape[1], dtype=torch.float32, device=flat.device)
        for start in range(0, flat.shape[0], rows):
            chunk = flat[start:start + rows]
            converted = buffer[:len(chunk)]
            converted.copy_(chunk)
            torch.mm(converted, texts.T, out=similarity[start:start + len(chunk)])
        return similarity.reshape(view.representatives, -1, len(prompts))

    def _as_maps(self, values: torch.Tensor, view: DecodedGeodesics) -> torch.Tensor:
        """(K, ..., M) per representative -> (M, H, W, ...) per pixel."""
        values = values[view.index]
        return values.movedim(-1, 0).reshape(values.shape[-1], view.height, view.width, *values.shape[1:-1])

    @torch.no_grad()
    def representative_step_relevancies(self, view: DecodedGeodesics, prompts: list[str],
                                        negatives: str | None = None) -> torch.Tensor:
        """(K, T, M) relevancy of each of M prompts at every geodesic step of each representative, finest
        level first (negatives "stepwise": against the canonical phrases at each step; "none": the
        similarity)."""
        negatives = negatives or self.config.negatives
        if negatives == "aggregated":
            raise InputError("query.negatives: aggregated combines the phrases after aggregation; it has no "
                             "per-step relevancy (use stepwise or none)")
        similarity = self.similarities(view, prompts)
        if negatives == "none":
            return similarity
        # min_j softmax(tau [s_p, s_j])[0] = sigmoid(tau (s_p - max_j s_j))
        return torch.sigmoid(self.config.relevancy_temperature * (similarity - view.canonical_max[..., None]))

    @torch.no_grad()
    def representative_relevancies(self, view: DecodedGeodesics, prompts: list[str], aggregation: str | None = None,
                                   negatives: str | None = None) -> torch.Tensor:
        """(K, M) aggregated relevancy of each of M prompts on each representative (see the module docstring for
        `negatives`): a pixel's is its representative's, so nothing is spread before the steps are aggregated."""
        aggregation, negatives = aggregation or self.config.aggregation, negatives or self.config.negatives
        if negatives != "aggregated":
            return aggregate(self.representative_step_relevancies(view, prompts, negatives).transpose(1, 2),
                             aggregation)
        prompt_score = aggregate(self.similarities(view, prompts).transpose(1, 2), aggregation)  # (K, M)
        strongest = aggregate(view.canonical.transpose(1, 2), aggregation).max(dim=-1).values  # (K,)
        return torch.sigmoid(self.config.relevancy_temperature * (prompt_score - strongest[:, None]))

    def step_relevancies(self, view: DecodedGeodesics, prompts: list[str],
                         negatives: str | None = None) -> torch.Tensor:
        """(M, H, W, T) relevancy of each of M prompts at every geodesic step, finest level first."""
        return self._as_maps(self.representative_step_relevancies(view, prompts, negatives), view)

    def relevancies(self, view: DecodedGeodesics, prompts: list[str], aggregation: str | None = None,
                    negatives: str | None = None) -> torch.Tensor:
        """(M, H, W) aggregated relevancy of each of M prompts."""
        return self._as_maps(self.representative_relevancies(view, prompts, aggregation, negatives), view)

    def step_relevancy(self, view: DecodedGeodesics, prompt: str) -> torch.Tensor:
        """(H, W, T) relevancy of `prompt` at every geodesic step, finest level first."""
        return self.step_relevancies(view, [prompt])[0]

    def relevancy(self, view: DecodedGeodesics, prompt: str, aggregation: str | None = None) -> torch.Tensor:
        """(H, W) aggregated relevancy of `prompt`."""
        return self.relevancies(view, [prompt], aggregation)[0]


def text_encoder(encoder_spec: dict, device: str = "auto") -> Callable[[list[str]], np.ndarray]:
    """`encode_text` of the encoder that made a run's features (so prompts share their space)."""
    from openhype.stages.encoders import build_encoder

    return build_encoder(encoder_spec, device=device).encode_text


def engine_for(store: RunStore, config: QueryConfig) -> QueryEngine:
    """The query engine of a run: its auto-encoder, its encoder's text side, on `query.device`."""
    device = resolve_device(config.device, "query.device")
    spec = store.mask_data(splits=()).encoder_spec
    return QueryEngine(store.autoencoder(), text_encoder(spec, config.device), config, device)


def renders_language(store: RunStore, name: str) -> bool:
    """Whether field NAME was trained on encoder features (`train.target=clip`) instead of tangents."""
    return store.train_info(name).get("target") == "clip"


@dataclasses.dataclass
class ViewQuery:
    """A rendered and decoded view: rgb (H, W, 3) float in [0, 1] on the CPU, its `DecodedGeodesics`, and the
    render time in seconds."""

    rgb: np.ndarray
    decoded: DecodedGeodesics
    render_s: float


@torch.no_grad()
def query_view(field: SceneField, engine: QueryEngine, camera: Camera, language: bool = False) -> ViewQuery:
    """Render `camera` with `field` and decode every pixel's geodesic (`language`: the field renders
    encoder features, scored directly)."""
    started = time.perf_counter()
    out = field.render(camera)
    render_s = time.perf_counter() - started
    return ViewQuery(out.rgb.clamp(0, 1).cpu().numpy(), engine.view(out.feature, language), render_s)
