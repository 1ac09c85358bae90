"""The evaluation stage: every annotated prompt of every test view, scored by the protocol.

Convention: one loop (`evaluate_views`) serves every source of per-view tangent maps: a trained field
(rendered) and the 2D baseline (the test views' own masks, no 3D field). A view is decoded once and
all its prompts are scored from that (a decoded view holds H*W*T features, so views are taken one at
a time). The result of each aggregation is one `results.json` mapping (DESIGN.md, "results.json"),
stored per field by the run store; it names the artifacts it was computed from (`made_from`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from openhype.core.config import Config, QueryConfig
from openhype.core.data import Frame, Scene
from openhype.core.device import resolve_device
from openhype.core.errors import InputError
from openhype.core.labels import LABEL_FORMATS, boxes_of, resize_relevancy
from openhype.core.latents import encode_masks
from openhype.core.mask_data import ImageMasks
from openhype.core.progress import progress_bar
from openhype.core.run_store import BASELINE_2D, RunStore
from openhype.outputs.protocol import Protocol, score_map, score_steps, summarise
from openhype.outputs.walk_fidelity import walk_fidelity
from openhype.query.composited import GaussianScorer, takes_gaussian_path
from openhype.query.engine import DecodedGeodesics, QueryEngine, aggregate, engine_for, renders_language
from openhype.query.gaussians import cached_decoded_gaussians
from openhype.stages.image_metrics import psnr
from openhype.stages.supervision import with_roots_at_origin
from representations.base import SceneField

# prompts scored together are limited so that their (M, H, W, T) relevancies stay near 256 MB
_RELEVANCY_BUDGET = 1 << 26


@dataclasses.dataclass
class ViewMaps:
    """What a source gives for one test frame: the tangent map (H, W, D), the render (H, W, 3) in
    [0, 1] or None, and the seconds it took to make the map; or, on the Gaussian path, no tangent map but
    the view's `relevancy` maps (`openhype.query.composited.CameraRelevancy`; `seconds` is then the RGB
    render's)."""

    tangent_map: torch.Tensor | None
    rgb: np.ndarray | None
    seconds: float
    language: bool = False  # the map holds encoder features (a field trained on clip targets), not tangents
    relevancy: Any = None


ViewSource = Callable[[Frame], ViewMaps]


@dataclasses.dataclass
class LabelledView:
    """A frame to evaluate: its prompts (each with `prompt`, `kind`, `mask` (h, w) bool and boxes: a
    synthetic scene's `PromptAnnotation` or a label file's `LabelledPrompt`) and the (h, w) the protocol
    runs at (the labels' own size; relevancy maps of another size are resized to it)."""

    frame: Frame
    prompts: list[Any]
    size: tuple[int, int]


def native_views(scene: Scene) -> list[LabelledView]:
    """The test views of a synthetic scene with their own annotations."""
    if scene.synthetic is None:
        raise InputError(f"{scene.root}: no prompt annotations (evaluate with --labels DIR --format ...)")
    frames = scene.split("test")
    if not frames:
        raise InputError(f"{scene.root}: no test views to evaluate")
    return [LabelledView(frame, scene.synthetic.annotations(frame), (frame.camera.height, frame.camera.width))
            for frame in frames]




def labelled_views(scene: Scene, folder: Path, label_format: str) -> list[LabelledView]:
    """The scene frames a label folder annotates (matched by image name, any split), with its prompts at
    the labels' size (each checked against its frame's before any mask is made). A folder without a
    single prompt is bad input: it would score nothing."""
    from openhype.core.labels import frame_size_lookup, match_frames, read_lerf_ovs, read_scannetpp

    if label_format not in LABEL_FORMATS:
        raise InputError(f"--format: {label_format!r} is not one of {', '.join(LABEL_FORMATS)}")
    sizes = frame_size_lookup({frame.name: (frame.camera.height, frame.camera.width) for frame in scene.frames})
    frames = (read_lerf_ovs if label_format == "lerf-ovs" else read_scannetpp)(folder, frame_size=sizes)
    matched = match_frames(frames, [frame.name for frame in scene.frames])
    if not any(labels.prompts for labels in matched.values()):
        raise InputError(f"{folder}: no prompts in its {len(matched)} label file(s) (every `objects` list is "
                         f"empty): nothing to evaluate")
    return [LabelledView(scene.frame(name), list(labels.prompts), (labels.height, labels.width))
            for name, labels in matched.items()]


def suite_name(label_format: str, query: QueryConfig, folder: Path,
               recorded: Callable[[str], str | None] = lambda suite: None) -> str:
    """The name results on a label folder are stored under: format, protocol preset, negatives if not the
    default, the folder's name (e.g. `lerf-ovs-langsplat-teatime`, `scannetpp-openhype-negatives-none-
    labels`). `recorded(name)` is the label folder the results of that name were computed on, if any: when
    it is another folder of the same name, a digest of this folder's path is added, so no folder's results
    replace another's."""
    negatives = "" if query.negatives == "stepwise" else f"-negatives-{query.negatives}"
    here = str(Path(folder).resolve())
    name = re.sub(r"[^A-Za-z0-9._-]", "_", Path(here).name) or "labels"
    suite = f"{label_format}-{query.protocol}{negatives}-{name}"
    if recorded(suite) not in (None, here):
        suite += "-" + hashlib.sha256(here.encode()).hexdigest()[:8]
    return suite


def _at_size(maps: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) or (H, W, T) maps resized to size (h, w) (bilinear, each step alone)."""
    if maps.shape[:2] == size:
        return maps
    if maps.ndim == 2:
        return resize_relevancy(maps, *size)
    return np.stack([resize_relevancy(maps[..., t], *size) for t in range(maps.shape[-1])], axis=-1)


class PixelRelevancy:
    """A view's maps on the pixel path: every pixel's decoded geodesic (`DecodedGeodesics`) scored by the engine;
    the step relevancies of a prompt are computed once for all protocols that share its negatives."""

    def __init__(self, engine: QueryEngine, decoded: DecodedGeodesics):
        self.engine, self.decoded = engine, decoded

    def prompt_group(self, prompts: int, protocols: dict[str, Protocol]) -> int:
        """How many prompts are scored at a time: their per-step maps within `_RELEVANCY_BUDGET` values."""
        decoded = self.decoded
        return max(1, _RELEVANCY_BUDGET // max(1, decoded.height * decoded.width * decoded.decoded.shape[1]))

    def maps(self, texts: list[str], protocols: dict[str, Protocol]) -> dict[str, np.ndarray]:
        """name -> (M, H, W) maps of `texts` (per step: (M, H, W, T)) under each protocol."""
        engine, decoded = self.engine, self.decoded
        steps = {negatives: engine.step_relevancies(decoded, texts, negatives)
                 for negatives in {p.negatives for p in protocols.values()} if negatives != "aggregated"}
        finals = {}
        for name, protocol in protocols.items():
            if protocol.per_step:
                finals[name] = steps[protocol.negatives].cpu().numpy()
            elif protocol.negatives == "aggregated":
                finals[name] = engine.relevancies(decoded, texts, protocol.aggregation, "aggregated").cpu().numpy()
            else:
                finals[name] = aggregate(steps[protocol.negatives], protocol.aggregation).cpu().numpy()
        return finals


def score_view(view: LabelledView, relevancy: Any, protocols: dict[str, Protocol]) -> dict[str, list[dict[str, Any]]]:
    """IoU and localisation hit of every prompt of one view, for each protocol, from the view's maps
    (`relevancy`: a `PixelRelevancy`, or the Gaussian path's `CameraRelevancy`), a group of prompts at a time
    (its `prompt_group`): one group's maps are held at a time."""
    group = relevancy.prompt_group(len(view.prompts), protocols)
    scored: dict[str, list[dict[str, Any]]] = {name: [] for name in protocols}
    for start in range(0, len(view.prompts), group):
        chunk = view.prompts[start:start + group]
        finals = relevancy.maps([p.prompt for p in chunk], protocols)
        for name, rows in _scored_group(view, chunk, finals, protocols).items():
            scored[name] += rows
        del finals  # before the next group's maps are made
    return scored


def _scored_group(view: LabelledView, chunk: list, finals: dict[str, np.ndarray],
                  protocols: dict[str, Protocol]) -> dict[str, list[dict[str, Any]]]:
    """The rows of one group of a view's prompts, from their maps `finals` (name -> (M, H, W) or (M, H, W, T))."""
    scored: dict[str, list[dict[str, Any]]] = {name: [] for name in protocols}
    for index, prompt in enumerate(chunk):
        boxes = boxes_of(prompt)
        for name, protocol in protocols.items():
            maps = _at_size(finals[name][index], view.size)
            score = score_steps if protocol.per_step else score_map
            value, hit_ = score(maps, prompt.mask, boxes, protocol)
            scored[name].append({"prompt": prompt.prompt, "kind": prompt.kind, "view": view.frame.name,
                                 "iou": value, "hit": hit_})
    return scored


def protocols_for(engine: QueryEngine, width: int, aggregations: tuple[str, ...]) -> dict[str, Protocol]:
    return {name: Protocol.for_width(width, dataclasses.replace(engine.config, aggregation=name))
            for name in aggregations}


def evaluate_views(store: RunStore, config: Config, name: str, source: ViewSource,
                   aggregations: tuple[str, ...], *, train_s: float | None = None, made_from: dict[str, str],
                   extra: dict[str, Any], progress: bool = True, views: list[LabelledView] | None = None,
                   engine: QueryEngine | None = None, one_off_timings: dict[str, Any] | None = None
                   ) -> dict[str, dict[str, Any]]:
    """results.json mappings (one per aggregation) of the maps `source` gives for each view (the native test
    views of a synthetic scene unless `views` are given). PSNR is the mean over views that have a render;
    timings are per view in ms: on the pixel path the query is render + traversal + decoding, on the Gaussian
    path scoring + compositing (the RGB render beside it is `render_ms_per_view`); `one_off_timings` are
    added to them (the Gaussian path's decode); `extra` keys are added to every mapping, `made_from` names
    the artifacts beside the auto-encoder."""
    engine = engine or engine_for(store, config.query)
    scene = store.scene()
    views = native_views(scene) if views is None else views
    protocols = protocols_for(engine, views[0].size[1], aggregations)
    prompts: dict[str, list] = {aggregation: [] for aggregation in aggregations}
    psnrs, map_s, traversal_s, decoding_s, query_s = [], [], [], [], []
    for view in progress_bar(views, desc=f"eval {name}", unit="view", enabled=progress):
        maps = source(view.frame)
        if maps.relevancy is None:
            decoded = engine.view(maps.tangent_map, maps.language)
            relevancy, timings = PixelRelevancy(engine, decoded), decoded.timings
        else:
            relevancy, timings = maps.relevancy, {"traversal_s": 0.0, "decoding_s": 0.0}
        if maps.rgb is not None:
            target = scene.load_image(view.frame).astype(np.float32) / 255.0
            psnrs.append(psnr(torch.from_numpy(maps.rgb), torch.from_numpy(target)))
        map_s.append(maps.seconds)
        traversal_s.append(timings["traversal_s"])
        decoding_s.append(timings["decoding_s"])
        view_protocols = protocols if view.size[1] == views[0].size[1] else \
            protocols_for(engine, view.size[1], aggregations)
        for aggregation, scored in score_view(view, relevancy, view_protocols).items():
            prompts[aggregation] += scored
        query_s.append(relevancy.seconds if maps.relevancy is not None
                       else maps.seconds + timings["traversal_s"] + timings["decoding_s"])
    timings = {"query_ms_per_view": 1000 * float(np.mean(query_s)),
               "render_ms_per_view": 1000 * float(np.mean(map_s)),
               "traversal_ms_per_view": 1000 * float(np.mean(traversal_s)),
               "decoding_ms_per_view": 1000 * float(np.mean(decoding_s))}
    timings.update(one_off_timings or {})
    encoder = store.mask_data(splits=()).encoder_name
    autoencoder = store.autoencoder_stamp()
    made_from = {"autoencoder": autoencoder.digest if autoencoder else None, **made_from}
    return {aggregation: {"field": name, "encoder": encoder, "protocol": protocols[aggregation].card(),
                          "summary": summarise(prompts[aggregation]), "prompts": prompts[aggregation],
                          "timings": {"train_s": train_s, **timings},
                          "psnr": float(np.mean(psnrs)) if psnrs else None, **extra, "made_from": made_from}
            for aggregation in aggregations}


def rendered_views(field: SceneField, language: bool = False) -> ViewSource:
    """A trained field's view source: render the frame, time it."""

    @torch.no_grad()
    def source(frame: Frame) -> ViewMaps:
        started = time.perf_counter()
        out = field.render(frame.camera)
        seconds = time.perf_counter() - started
        return ViewMaps(out.feature, out.rgb.clamp(0, 1).cpu().numpy(), seconds, language)

    return source


def composited_views(field: SceneField, scorer: GaussianScorer) -> ViewSource:
    """The Gaussian path's view source: the RGB render (for PSNR, timed) and the view's composited maps."""

    @torch.no_grad()
    def source(frame: Frame) -> ViewMaps:
        started = time.perf_counter()
        rgb = field.render(frame.camera).rgb.clamp(0, 1).cpu().numpy()
        return ViewMaps(None, rgb, time.perf_counter() - started, relevancy=scorer.view(frame.camera))

    return source


def evaluate_field(store: RunStore, config: Config, kind: str, variant: str | None = None,
                   aggregations: tuple[str, ...] | None = None, progress: bool = True,
                   views: list[LabelledView] | None = None) -> dict[str, dict[str, Any]]:
    """results.json contents for the trained field `kind` (or its `variant`), one per aggregation
    (default: the config's), on `views` (default: the scene's own test annotations)."""
    name = store.field_name(kind, variant)
    stamp = store.current_field_stamp(name)
    field = store.load_field(name, resolve_device(config.query.device, "query.device"))
    train_info = store.train_info(name)
    language = renders_language(store, name)
    engine, one_off, source = engine_for(store, config.query), None, None
    if takes_gaussian_path(config.query, field, f"the {name} field", language):
        gaussians = cached_decoded_gaussians(store, name, field, engine)
        scorer = GaussianScorer(engine, field, gaussians)
        one_off = {"gaussian_decode_s": gaussians.seconds, "gaussian_decode_cached": gaussians.cached,
                   "gaussians": gaussians.count}
        source = composited_views(field, scorer)
    extra = {"train": {"target": train_info.get("target"), "feature_loss": train_info.get("feature_loss"),
                       "steps": train_info.get("steps"), "gaussian_anchor": train_info.get("gaussian_anchor")},
             "lift": train_info.get("lift"), "field_megabytes": field_megabytes(field),
             "query": "language features scored directly (no traversal)" if language else
                      "geodesic traversal of each Gaussian, relevancy composited" if source is not None else
                      "geodesic traversal of each pixel"}
    aggregations = tuple(aggregations or (config.query.aggregation,))
    results = evaluate_views(store, config, name, source or rendered_views(field, language), aggregations,
                             train_s=train_info.get("train_s"), made_from={"field": stamp.digest}, extra=extra,
                             progress=progress, views=views, engine=engine, one_off_timings=one_off)
    if views is None and not language:  # the scene's own hierarchy: how the rendered pixels' walks follow it

        @torch.no_grad()
        def rendered(frame: Frame, pixels: torch.Tensor) -> torch.Tensor:
            return field.render(frame.camera, pixels=pixels.to(engine.device)).feature

        _add_walks(results, store.scene(), engine, rendered)
    return results


def _add_walks(results: dict[str, dict[str, Any]], scene: Scene, engine: QueryEngine,
               tangents_of: Callable[[Frame, torch.Tensor], torch.Tensor]) -> None:
    """Add the walk fidelity (`walk_fidelity`) to every aggregation's results, with its seconds."""
    started = time.perf_counter()
    walks = walk_fidelity(scene, engine, tangents_of)
    if walks is None:
        return
    walks["seconds"] = time.perf_counter() - started
    for mapping in results.values():
        mapping["walks"] = walks


def field_megabytes(field: SceneField) -> float:
    """Size of the field's parameters and buffers in MB (its memory as a scene representation)."""
    tensors = list(field.parameters()) + list(field.buffers())
    return sum(t.numel() * t.element_size() for t in tensors) / 1e6


@torch.no_grad()
def baseline_2d_tangent_map(store: RunStore, record: ImageMasks, root_target: str = "extrapolated") -> torch.Tensor:
    """(H, W, D) tangent map of a test view WITHOUT a 3D field: each pixel takes the extrapolated latent of
    the smallest test-view mask covering it (the same mask generator, encoder and auto-encoder), the view's
    root at the origin under `root_target = origin` as the field's (`train.root_target`); pixels no mask covers
    get the zero vector (the origin). The paper's "2D" row."""
    model = store.autoencoder()
    height, width = record.mask_shape[1:]
    tangent_map = torch.zeros(height, width, model.spec.latent_dim)
    if len(record) == 0:
        return tangent_map
    device = next(model.parameters()).device
    _, _, targets = encode_masks(model, torch.from_numpy(record.features).float().to(device))
    targets = with_roots_at_origin(targets.cpu(), record.tree.view_roots(), root_target)
    smallest = torch.from_numpy(record.smallest_covering())
    covered = smallest >= 0
    tangent_map[covered] = targets[smallest[covered]]
    return tangent_map


def evaluate_baseline_2d(store: RunStore, config: Config, aggregations: tuple[str, ...] | None = None,
                         progress: bool = True, views: list[LabelledView] | None = None) -> dict[str, dict[str, Any]]:
    """results.json contents of the 2D baseline on the test views (masks of the preprocessed test views)."""
    mask_data = store.mask_data()
    records = {record.name: record for record in mask_data.test + mask_data.train}  # label files may name either

    def source(frame: Frame) -> ViewMaps:
        if frame.name not in records:
            raise InputError(f"{store.preprocess_dir}: no masks for {frame.name}; run preprocess again")
        started = time.perf_counter()
        tangent_map = baseline_2d_tangent_map(store, records[frame.name], config.train.root_target)
        return ViewMaps(tangent_map, None, time.perf_counter() - started)

    results = evaluate_views(store, config, BASELINE_2D, source, tuple(aggregations or (config.query.aggregation,)),
                             made_from={"preprocess": store.preprocess_stamp().digest},
                             extra={"field_megabytes": None}, progress=progress, views=views)
    if views is None:
        engine = engine_for(store, config.query)

        def masks_of(frame: Frame, pixels: torch.Tensor) -> torch.Tensor:
            tangent_map = baseline_2d_tangent_map(store, records[frame.name], config.train.root_target)
            return tangent_map.reshape(-1, tangent_map.shape[-1])[pixels]

        _add_walks(results, store.scene(), engine, masks_of)
    return results
