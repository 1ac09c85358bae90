"""The stages after preprocessing, as functions over a run directory (the verbs call these).

Convention: a `Run` bundles a run directory's paths, its resolved config and the scene it was made
from (RUN/run.json). Each stage reads what the earlier stages wrote and writes its own outputs
atomically: `RUN/field/KIND/field.pt` (trained field), `RUN/field/KIND/train.json` (timings, PSNR),
`RUN/eval/results.json` (metrics, see DESIGN.md).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from hyperbolic.autoencoder import HyperbolicAutoencoder
from openhype import atomic
from openhype.config import Config, to_dict
from openhype.data import Scene, load_scene
from openhype.errors import InputError
from openhype.evaluation import Protocol, hit, iou, localisation_peaks, segment, summarise
from openhype.image_metrics import psnr
from openhype.latents import load_mask_latents
from openhype.preprocess import MaskData, load_mask_data
from openhype.query import DecodedView, QueryEngine
from openhype.run_dir import RunPaths
from openhype.supervision import build_supervision
from openhype.training import train_field
from representations.base import SceneField, build_field, registered_fields


@dataclasses.dataclass
class Run:
    paths: RunPaths
    config: Config

    @functools.cached_property
    def info(self) -> dict[str, Any]:
        try:
            return json.loads(self.paths.run_info.read_text())
        except FileNotFoundError:
            raise InputError(f"{self.paths.run_info}: missing; run `openhype preprocess SCENE RUN` first") from None
        except json.JSONDecodeError as error:
            raise InputError(f"{self.paths.run_info}: not valid JSON ({error})") from None

    @functools.cached_property
    def scene(self) -> Scene:
        return load_scene(Path(self.info["scene"]))

    @functools.cached_property
    def mask_data(self) -> MaskData:
        return load_mask_data(self.paths)

    @functools.cached_property
    def autoencoder(self) -> HyperbolicAutoencoder:
        if not self.paths.autoencoder_checkpoint.exists():
            raise InputError(f"{self.paths.autoencoder_checkpoint}: missing; run `openhype train-ae RUN` first")
        return HyperbolicAutoencoder.load(self.paths.autoencoder_checkpoint)[0]

    def query_engine(self, **query_overrides: Any) -> QueryEngine:
        query = dataclasses.replace(self.config.query, **query_overrides)
        return QueryEngine(self.autoencoder, self.mask_data.encode_text, query)


def _field_config(config: Config, kind: str) -> Any:
    if kind not in registered_fields():
        raise InputError(f"field.kind: unknown {kind!r} (registered: {', '.join(registered_fields())})")
    return getattr(config.field, kind)


def new_field(run: Run, kind: str) -> SceneField:
    torch.manual_seed(run.config.train.seed)
    return build_field(kind, _field_config(run.config, kind), run.scene.scene_init())


def train_run_field(run: Run, kind: str, progress: bool = True) -> dict[str, Any]:
    """Train field `kind` with RGB + feature supervision; resumes from RUN/field/KIND/checkpoint.pt."""
    latents = load_mask_latents(run.paths.latents)
    supervision = build_supervision(run.mask_data, latents, run.config.train)
    field = new_field(run, kind)
    history = train_field(field, run.scene, run.config.train.steps, seed=run.config.train.seed,
                          supervision=supervision, progress=progress,
                          checkpoint_path=run.paths.field_checkpoint(kind),
                          checkpoint_every=run.config.train.checkpoint_every)
    torch_path = run.paths.field(kind) / "field.pt"
    with atomic.atomic_path(torch_path) as temporary:
        torch.save({"kind": kind, "config": to_dict(_field_config(run.config, kind)),
                    "state_dict": field.state_dict()}, temporary)
    summary = {"kind": kind, "steps": run.config.train.steps, "train_s": history["seconds"],
               "final_rgb_loss": history["rgb_loss"][-1] if history["rgb_loss"] else None,
               "final_feature_loss": history["feature_loss"][-1] if history["feature_loss"] else None,
               "target": run.config.train.target, "feature_loss": run.config.train.feature_loss}
    atomic.write_json(run.paths.field(kind) / "train.json", summary)
    return summary


def load_trained_field(run: Run, kind: str) -> SceneField:
    path = run.paths.field(kind) / "field.pt"
    if not path.exists():
        raise InputError(f"{path}: missing; run `openhype train RUN --field {kind}` first")
    saved = torch.load(path, map_location="cpu", weights_only=False)
    field = new_field(run, kind)
    field.load_state_dict(saved["state_dict"])
    return field.eval()


@dataclasses.dataclass
class ViewQuery:
    """A rendered and decoded test view."""

    rgb: np.ndarray  # (H, W, 3) float in [0, 1]
    decoded: DecodedView
    render_s: float


@torch.no_grad()
def query_view(field: SceneField, engine: QueryEngine, camera) -> ViewQuery:
    started = time.perf_counter()
    out = field.render(camera)
    render_s = time.perf_counter() - started
    return ViewQuery(out.rgb.clamp(0, 1).numpy(), engine.decode_view(out.feature), render_s)


def score_view(engine: QueryEngine, scene: Scene, frame, decoded: DecodedView,
               protocol: Protocol) -> list[dict[str, Any]]:
    """IoU and localisation hit of every annotated prompt of one test view."""
    if scene.synthetic is None:
        raise InputError(f"{scene.root}: no prompt annotations (evaluation needs a synthetic scene)")
    prompts = []
    for annotation in scene.synthetic.annotations(frame):
        relevancy = engine.relevancy(decoded, annotation.prompt, protocol.aggregation).numpy()
        prompts.append({"prompt": annotation.prompt, "kind": annotation.kind, "view": frame.name,
                        "iou": iou(segment(relevancy, protocol), annotation.mask),
                        "hit": hit(localisation_peaks(relevancy, protocol), annotation.box)})
    return prompts


def protocols_for(engine: QueryEngine, width: int, aggregations: tuple[str, ...]) -> dict[str, Protocol]:
    return {name: Protocol.for_width(width, dataclasses.replace(engine.config, aggregation=name))
            for name in aggregations}


def results_record(kind: str, encoder: str, protocol: Protocol, prompts: list[dict[str, Any]],
                   timings: dict[str, Any], psnr_db: float | None, extra: dict[str, Any] | None = None) -> dict:
    """One results.json (DESIGN.md)."""
    return {"field": kind, "encoder": encoder, "protocol": protocol.card(), "summary": summarise(prompts),
            "prompts": prompts, "timings": timings, "psnr": psnr_db, **(extra or {})}


def evaluate_run(run: Run, kind: str, aggregations: tuple[str, ...] | None = None,
                 progress: bool = True) -> dict[str, dict[str, Any]]:
    """results.json contents for the trained field `kind`, one per aggregation (default: the config's).
    Views are rendered and decoded one at a time (a decoded view holds H*W*T features)."""
    aggregations = tuple(aggregations or (run.config.query.aggregation,))
    field = load_trained_field(run, kind)
    engine = run.query_engine()
    frames = run.scene.split("test")
    if not frames:
        raise InputError(f"{run.scene.root}: no test views to evaluate")
    protocols = protocols_for(engine, frames[0].camera.width, aggregations)
    prompts: dict[str, list] = {name: [] for name in aggregations}
    psnrs, render_s, traversal_s, decoding_s = [], [], [], []
    for frame in tqdm(frames, desc=f"eval {kind}", unit="view", disable=not progress):
        view = query_view(field, engine, frame.camera)
        target = run.scene.load_image(frame).astype(np.float32) / 255.0
        psnrs.append(psnr(torch.from_numpy(view.rgb), torch.from_numpy(target)))
        render_s.append(view.render_s)
        traversal_s.append(view.decoded.timings["traversal_s"])
        decoding_s.append(view.decoded.timings["decoding_s"])
        for name in aggregations:
            prompts[name] += score_view(engine, run.scene, frame, view.decoded, protocols[name])
    train_info_path = run.paths.field(kind) / "train.json"
    train_info = json.loads(train_info_path.read_text()) if train_info_path.exists() else {}
    timings = {"train_s": train_info.get("train_s"),
               "query_ms_per_view": 1000 * float(np.mean(np.add(np.add(render_s, traversal_s), decoding_s))),
               "render_ms_per_view": 1000 * float(np.mean(render_s)),
               "traversal_ms_per_view": 1000 * float(np.mean(traversal_s)),
               "decoding_ms_per_view": 1000 * float(np.mean(decoding_s))}
    extra = {"train": {"target": train_info.get("target"), "feature_loss": train_info.get("feature_loss")}}
    return {name: results_record(kind, run.mask_data.encoder_name, protocols[name], prompts[name], timings,
                                 float(np.mean(psnrs)), extra) for name in aggregations}
