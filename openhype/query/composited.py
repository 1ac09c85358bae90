"""The Gaussian query path (`query.path = gaussians`): a view's relevancy at the cost of one render, every
prompt scored on the decoded Gaussians and composited per view by the field's own rasteriser.

Convention: a field with Gaussians answers per Gaussian with `query.gaussian_features`; their geodesics are
decoded once and cached in the run (`openhype.query.gaussians.cached_decoded_gaussians`). A prompt's
relevancy per representative, per step (K, T) or aggregated (K,), with the same negatives and aggregation as a
pixel's, is computed once per prompt and kept (`GaussianScorer`); a view's map is the composite
sum_i w_i(p) r_i + (1 - a(p)) r_origin, with the origin's relevancy behind the Gaussians (where the
rendered path's feature, the blend of the Gaussians' features, shrinks to the zero vector). The relevancy
of a blend is not the blend of relevancies (the decoder is not linear), so this path is measured against
the exact one (`benchmarks/bench_query.py`, compare's `pixel-path` row); `query.path=auto` takes it for a
field with Gaussians (within one point of the exact path over 3 seeds on two scenes).
Maps are (M, H, W) per prompt, or (M, H, W, T) per step, NumPy, as `openhype.outputs.evaluation.score_view` takes.
Working memory (`GaussianScorer.plan`): a view's prompts are scored a group at a time and their relevancies
composited a group of channels at a time (a channel: one prompt's relevancy at one step, or aggregated); the
memory asked is what the groups need, at most `query.memory_mb`, shrunk to what the machine has
(`openhype.core.memory_limits.granted`) down to one prompt's maps and one channel. The groups change the
memory, not the maps: each channel is composited alone by the rasteriser's product (identical at one thread;
on several, the parallel sums round by the group's width: an IoU moved by 0.005 on the test run).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from openhype.core.config import QueryConfig
from openhype.core.errors import InputError
from openhype.core.memory_limits import granted
from openhype.query.engine import QueryEngine
from openhype.query.gaussians import DecodedGaussians
from representations.base import Camera, GaussianField, SceneField, has_gaussians


def takes_gaussian_path(config: QueryConfig, field: SceneField, where: str, language: bool = False) -> bool:
    """Whether a query of `field` runs on its Gaussians (`query.path`: auto takes them when the field has
    them and renders tangent features); `InputError` naming `where` when `gaussians` is asked of a field
    without them."""
    if config.path == "pixels":
        return False
    if config.path == "gaussians" and (language or not has_gaussians(field)):
        what = "renders encoder features (no geodesic)" if language else "has no Gaussians"
        raise InputError(f"query.path=gaussians: {where} {what}; use query.path=pixels")
    return has_gaussians(field) and not language


PROMPTS_AT_ONCE = 64  # at most this many prompts' maps at a time, whatever the memory


class GaussianScorer:
    """Per-representative relevancies of prompts (computed once per prompt and setting) and their composites.

    Relevancies are kept per decoded representative (K of them: the codebook's centres), not per Gaussian:
    (M, K) aggregated, (M, K, T) per step. They are spread to the N Gaussians only to be composited, a group
    of channels at a time (`plan`)."""

    def __init__(self, engine: QueryEngine, field: GaussianField, gaussians: DecodedGaussians):
        if not has_gaussians(field):
            raise TypeError(f"GaussianScorer needs a field with Gaussians, not {type(field).__name__}")
        self.engine, self.field, self.gaussians = engine, field, gaussians
        # the zero vector: what shows where no Gaussian covers a pixel (one decode)
        self.origin = engine.decode_view(torch.zeros(1, 1, field.feature_dim, device=engine.device))
        self._kept: dict[tuple, torch.Tensor] = {}

    def _per(self, where: str, texts: list[str], key: tuple, compute) -> torch.Tensor:
        """(M, K, ...) relevancies of `texts` on the representatives or the origin (`where`), each text computed
        once per `key`."""
        view = self.gaussians.decoded if where == "gaussians" else self.origin
        missing = [text for text in dict.fromkeys(texts) if (where, text, key) not in self._kept]
        if missing:
            for text, values in zip(missing, compute(view, missing)):
                self._kept[(where, text, key)] = values
        return torch.stack([self._kept[(where, text, key)] for text in texts])

    def step_relevancies(self, texts: list[str], negatives: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(M, K, T) per representative and (M, T) at the origin."""
        def compute(view, missing):
            return self.engine.representative_step_relevancies(view, missing, negatives).permute(2, 0, 1)

        key = ("steps", negatives)
        return self._per("gaussians", texts, key, compute), self._per("origin", texts, key, compute)[:, 0]

    def relevancies(self, texts: list[str], aggregation: str, negatives: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(M, K) aggregated per representative and (M,) at the origin."""
        def compute(view, missing):
            return self.engine.representative_relevancies(view, missing, aggregation, negatives).T

        key = ("aggregated", aggregation, negatives)
        return self._per("gaussians", texts, key, compute), self._per("origin", texts, key, compute)[:, 0]

    def representative_relevancy(self, prompt: str, step: int | None) -> tuple[torch.Tensor, torch.Tensor]:
        """(K,) and (): one prompt, aggregated (the engine's settings) or at geodesic `step` (1 = finest). Kept per
        prompt and setting: the viewer's colours (spread by `DecodedGaussians.spread`) and its map of the same
        selection are scored once."""
        config = self.engine.config
        if step is None:
            per, origin = self.relevancies([prompt], config.aggregation, config.negatives)
        else:
            per, origin = self.step_relevancies([prompt], config.negatives)
            per, origin = per[..., step - 1], origin[..., step - 1]
        return per[0], origin[0]

    def plan(self, camera: Camera, prompts: int, channels: int, maps: int) -> tuple[int, int]:
        """(prompts scored at a time, channels composited at a time) for `prompts` prompts on `camera`, each
        composited `channels` at once (T per step, 1 aggregated) into `maps` float32 maps in all (every
        protocol's). A prompt's maps and its relevancies spread as channels: 4 (H W + K) bytes a map; a channel
        composited: its (N,) float32 spread and the rasteriser's copy, its band images and their concatenation,
        8 (N + H W) bytes. Asked: the whole group's (at most `PROMPTS_AT_ONCE` prompts), capped by
        `query.memory_mb`; granted down to one prompt's maps and one channel (module docstring)."""
        pixels = camera.height * camera.width
        per_map = 4 * (pixels + self.gaussians.decoded.representatives)
        per_channel = 8 * (self.gaussians.count + pixels)
        per_prompt = maps * per_map + channels * per_channel
        group = max(1, min(prompts, PROMPTS_AT_ONCE))
        smallest = maps * per_map + per_channel
        budget = self.engine.config.memory_mb
        memory = granted(max(smallest, min(group * per_prompt, budget * 2**20)), smallest,
                         f"the Gaussian path's working memory ({self.gaussians.count:,} Gaussians, "
                         f"{camera.width}x{camera.height})", f"query.memory_mb (now {budget})")
        group = max(1, min(group, memory // per_prompt))
        return group, int(max(1, (memory - group * maps * per_map) // per_channel))

    def composite(self, camera: Camera, per_representative: torch.Tensor, origin: torch.Tensor,
                  at_once: int | None = None) -> torch.Tensor:
        """(M, K, ...) relevancies per representative, (M, ...) at the origin -> (M, H, W, ...) maps of `camera`,
        composited `at_once` channels at a time (default: `plan`'s for these M prompts)."""
        shape = per_representative.shape
        prompts, steps = shape[0], int(np.prod(shape[2:], dtype=np.int64))  # a prompt's channels: T or 1
        at_once = at_once or self.plan(camera, prompts, steps, steps)[1]
        channels = per_representative.reshape(prompts, shape[1], steps).permute(1, 0, 2).reshape(shape[1], -1)  # (K, C)
        maps, alpha = None, None
        for start in range(0, channels.shape[1], at_once):
            stop = min(channels.shape[1], start + at_once)
            spread = self.gaussians.spread(channels[:, start:stop])  # (N, c) of at most `at_once` channels
            image, alpha = self.field.composite_values(camera, spread)
            del spread
            image = image.reshape(-1, stop - start)  # (H W, c): channel start + j is prompt m's step t
            if maps is None:
                maps = torch.empty(prompts, image.shape[0], steps, dtype=image.dtype, device=image.device)
            for prompt in range(start // steps, (stop - 1) // steps + 1):
                first, last = max(start, prompt * steps), min(stop, (prompt + 1) * steps)
                maps[prompt, :, first - prompt * steps:last - prompt * steps] = image[:, first - start:last - start]
            del image
        behind = (1.0 - alpha).reshape(-1, 1)  # (H W, 1): the origin shows through what the Gaussians leave
        origin = origin.reshape(prompts, 1, steps).to(maps.device)
        for prompt in range(prompts):
            maps[prompt] += behind * origin[prompt]
        return maps.reshape(prompts, camera.height, camera.width, *shape[2:])

    def view(self, camera: Camera) -> CameraRelevancy:
        return CameraRelevancy(self, camera)


class CameraRelevancy:
    """One camera's maps on the Gaussian path (what `openhype.outputs.evaluation.score_view` scores); `seconds`
    accumulates the scoring and compositing time."""

    def __init__(self, scorer: GaussianScorer, camera: Camera):
        self.scorer, self.camera, self.seconds = scorer, camera, 0.0
        self.at_once: int | None = None  # channels composited at a time: the last `prompt_group`'s plan

    def prompt_group(self, prompts: int, protocols: dict[str, Any]) -> int:
        """How many of a view's `prompts` are scored at a time under `protocols` (`GaussianScorer.plan`); `maps`
        composites their channels as many at a time as that plan gives."""
        steps = [self.scorer.engine.config.steps if protocol.per_step else 1 for protocol in protocols.values()]
        group, self.at_once = self.scorer.plan(self.camera, prompts, max(steps), sum(steps))
        return group

    @torch.no_grad()
    def maps(self, texts: list[str], protocols: dict[str, Any]) -> dict[str, np.ndarray]:
        """name -> (M, H, W) maps of `texts` (per step: (M, H, W, T)) under each `outputs.protocol.Protocol`."""
        started = time.perf_counter()
        out: dict[str, Any] = {}
        for name, protocol in protocols.items():
            if protocol.per_step:
                per, origin = self.scorer.step_relevancies(texts, protocol.negatives)
            else:
                per, origin = self.scorer.relevancies(texts, protocol.aggregation, protocol.negatives)
            out[name] = self.scorer.composite(self.camera, per, origin, self.at_once).cpu().numpy()
        self.seconds += time.perf_counter() - started
        return out

    def relevancy(self, prompt: str, step: int | None = None) -> torch.Tensor:
        """(H, W) one prompt's map: aggregated (the engine's settings), or at geodesic `step` (1 = finest)."""
        started = time.perf_counter()
        per, origin = self.scorer.representative_relevancy(prompt, step)
        result = self.scorer.composite(self.camera, per[None], origin[None])[0]
        self.seconds += time.perf_counter() - started
        return result
