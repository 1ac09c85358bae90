"""The stages after preprocessing, as functions over a run directory (the verbs call these).

Convention: a `Run` bundles a run directory's paths, its resolved config and the scene it was made
from (RUN/run.json). Each stage reads what the earlier stages wrote and writes its own outputs
atomically: `RUN/field/KIND/field.pt` (trained field), `RUN/field/KIND/train.json` (timings, PSNR),
`RUN/eval/results.json` (metrics, see DESIGN.md).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from hyperbolic.autoencoder import HyperbolicAutoencoder
from openhype import atomic
from openhype.config import Config, section_from_dict, to_dict
from openhype.data import Scene, load_scene
from openhype.errors import InputError
from openhype.evaluation import Protocol, hit, iou, localisation_peaks, segment, summarise
from openhype.image_metrics import psnr
from openhype.latents import load_mask_latents
from openhype.preprocess import MaskData, load_mask_data
from openhype.query import DecodedView, QueryEngine, aggregate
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

    def with_config(self, config: Config) -> "Run":
        """The same run under another config (an ablation), sharing what was already loaded."""
        other = Run(self.paths, config)
        for name in ("info", "scene", "mask_data", "autoencoder"):
            if name in self.__dict__:  # functools.cached_property keeps its value in the instance dict
                other.__dict__[name] = self.__dict__[name]
        return other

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


def train_run_autoencoder(run: Run, progress: bool = True) -> dict[str, Any]:
    """Train the auto-encoder on the run's train masks; write its checkpoint and every mask's latent and
    extrapolated target (RUN/autoencoder)."""
    from openhype.autoencoder_training import ImageHierarchy, train_autoencoder
    from openhype.latents import compute_mask_latents, save_mask_latents

    mask_data = load_mask_data(run.paths, splits=("train",))
    hierarchies = [ImageHierarchy(record.features, record.parent) for record in mask_data.train if len(record)]
    result = train_autoencoder(hierarchies, run.config.autoencoder, progress=progress)
    result.model.save(run.paths.autoencoder_checkpoint, metadata={
        "encoder": mask_data.encoder_name, "best_epoch": result.best_epoch,
        "epoch_losses": result.epoch_losses, "seconds_per_epoch": result.seconds_per_epoch})
    latents = compute_mask_latents(result.model, [r.name for r in mask_data.train],
                                   [r.features for r in mask_data.train])
    save_mask_latents(run.paths.latents, latents)
    run.__dict__.pop("autoencoder", None)  # a cached older model must not outlive its retraining
    return {"images": len(hierarchies), "masks": len(latents.latents), "best_loss": min(result.epoch_losses),
            "best_epoch": result.best_epoch, "seconds_per_epoch": result.seconds_per_epoch}


def field_dir(run: Run, kind: str, variant: str | None = None) -> Path:
    """RUN/field/KIND, or RUN/field/KIND-VARIANT for an ablation trained beside it."""
    return run.paths.field(kind if variant is None else f"{kind}-{variant}")


def training_fingerprint(run: Run, kind: str, targets: torch.Tensor) -> str:
    """What a resumed training must share with its checkpoint: the field and training settings (all but
    the step count, so training can be extended), the scene and the feature targets."""
    train = {k: v for k, v in to_dict(run.config.train).items() if k not in ("steps", "checkpoint_every")}
    payload = json.dumps({"kind": kind, "field": to_dict(_field_config(run.config, kind)), "train": train,
                          "scene": str(run.info.get("scene"))}, sort_keys=True, default=str).encode()
    return hashlib.sha256(payload + targets.numpy().tobytes()).hexdigest()


def train_run_field(run: Run, kind: str, progress: bool = True, variant: str | None = None) -> dict[str, Any]:
    """Train field `kind` with RGB + feature supervision; resumes from RUN/field/KIND/checkpoint.pt."""
    latents = load_mask_latents(run.paths.latents)
    supervision = build_supervision(run.mask_data, latents, run.config.train)
    field = new_field(run, kind)
    history = train_field(field, run.scene, run.config.train.steps, seed=run.config.train.seed,
                          supervision=supervision, progress=progress,
                          checkpoint_path=field_dir(run, kind, variant) / "checkpoint.pt",
                          checkpoint_every=run.config.train.checkpoint_every,
                          fingerprint=training_fingerprint(run, kind, supervision.targets))
    torch_path = field_dir(run, kind, variant) / "field.pt"
    with atomic.atomic_path(torch_path) as temporary:
        torch.save({"kind": kind, "config": to_dict(_field_config(run.config, kind)),
                    "state_dict": field.state_dict()}, temporary)
    summary = {"kind": kind, "steps": run.config.train.steps, "train_s": history["seconds"],
               "final_rgb_loss": history["rgb_loss"][-1] if history["rgb_loss"] else None,
               "final_feature_loss": history["feature_loss"][-1] if history["feature_loss"] else None,
               "target": run.config.train.target, "feature_loss": run.config.train.feature_loss}
    atomic.write_json(field_dir(run, kind, variant) / "train.json", summary)
    return summary


def load_trained_field(run: Run, kind: str, variant: str | None = None) -> SceneField:
    path = field_dir(run, kind, variant) / "field.pt"
    if not path.exists():
        raise InputError(f"{path}: missing; run `openhype train RUN --field {kind}` first")
    saved = torch.load(path, map_location="cpu", weights_only=False)
    # the field is rebuilt with the settings it was trained with, not today's defaults
    field_config = section_from_dict(type(_field_config(run.config, kind)), saved["config"], f"{path}: config")
    torch.manual_seed(run.config.train.seed)
    field = build_field(kind, field_config, run.scene.scene_init())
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


# prompts scored together are limited so that their (M, H, W, T) relevancies stay near 256 MB
_RELEVANCY_BUDGET = 1 << 26


def score_view(engine: QueryEngine, scene: Scene, frame, decoded: DecodedView,
               protocols: dict[str, Protocol]) -> dict[str, list[dict[str, Any]]]:
    """IoU and localisation hit of every annotated prompt of one test view, for each protocol (they
    differ in aggregation); each prompt's step relevancy is computed once for all of them."""
    if scene.synthetic is None:
        raise InputError(f"{scene.root}: no prompt annotations (evaluation needs a synthetic scene)")
    annotations = scene.synthetic.annotations(frame)
    group = max(1, _RELEVANCY_BUDGET // max(1, decoded.decoded.shape[0] * decoded.decoded.shape[1]))
    scored: dict[str, list[dict[str, Any]]] = {name: [] for name in protocols}
    for start in range(0, len(annotations), group):
        chunk = annotations[start:start + group]
        steps = engine.step_relevancies(decoded, [a.prompt for a in chunk])
        for annotation, step_relevancy in zip(chunk, steps):
            for name, protocol in protocols.items():
                relevancy = aggregate(step_relevancy, protocol.aggregation).numpy()
                scored[name].append({"prompt": annotation.prompt, "kind": annotation.kind, "view": frame.name,
                                     "iou": iou(segment(relevancy, protocol), annotation.mask),
                                     "hit": hit(localisation_peaks(relevancy, protocol), annotation.box)})
    return scored


def protocols_for(engine: QueryEngine, width: int, aggregations: tuple[str, ...]) -> dict[str, Protocol]:
    return {name: Protocol.for_width(width, dataclasses.replace(engine.config, aggregation=name))
            for name in aggregations}


def results_record(kind: str, encoder: str, protocol: Protocol, prompts: list[dict[str, Any]],
                   timings: dict[str, Any], psnr_db: float | None, extra: dict[str, Any] | None = None) -> dict:
    """One results.json (DESIGN.md)."""
    return {"field": kind, "encoder": encoder, "protocol": protocol.card(), "summary": summarise(prompts),
            "prompts": prompts, "timings": timings, "psnr": psnr_db, **(extra or {})}


def evaluate_run(run: Run, kind: str, aggregations: tuple[str, ...] | None = None,
                 progress: bool = True, variant: str | None = None) -> dict[str, dict[str, Any]]:
    """results.json contents for the trained field `kind`, one per aggregation (default: the config's).
    Views are rendered and decoded one at a time (a decoded view holds H*W*T features)."""
    aggregations = tuple(aggregations or (run.config.query.aggregation,))
    field = load_trained_field(run, kind, variant)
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
        for name, scored in score_view(engine, run.scene, frame, view.decoded, protocols).items():
            prompts[name] += scored
    train_info_path = field_dir(run, kind, variant) / "train.json"
    train_info = json.loads(train_info_path.read_text()) if train_info_path.exists() else {}
    timings = {"train_s": train_info.get("train_s"),
               "query_ms_per_view": 1000 * float(np.mean(np.add(np.add(render_s, traversal_s), decoding_s))),
               "render_ms_per_view": 1000 * float(np.mean(render_s)),
               "traversal_ms_per_view": 1000 * float(np.mean(traversal_s)),
               "decoding_ms_per_view": 1000 * float(np.mean(decoding_s))}
    extra = {"train": {"target": train_info.get("target"), "feature_loss": train_info.get("feature_loss")},
             "field_megabytes": field_megabytes(field)}
    return {name: results_record(kind, run.mask_data.encoder_name, protocols[name], prompts[name], timings,
                                 float(np.mean(psnrs)), extra) for name in aggregations}


def field_megabytes(field: SceneField) -> float:
    """Size of the field's parameters and buffers in MB (its memory as a scene representation)."""
    tensors = list(field.parameters()) + list(field.buffers())
    return sum(t.numel() * t.element_size() for t in tensors) / 1e6


@torch.no_grad()
def baseline_2d_tangent_map(run: Run, record) -> torch.Tensor:
    """(H, W, D) tangent map of a test view WITHOUT a 3D field: each pixel takes the extrapolated latent of
    the smallest test-view mask covering it (the same mask generator, encoder and auto-encoder); pixels no
    mask covers get the zero vector (the origin). The paper's "2D" row."""
    from hyperbolic import lorentz

    model = run.autoencoder
    height, width = record.mask_shape[1:]
    tangent_map = torch.zeros(height, width, model.spec.latent_dim)
    if len(record) == 0:
        return tangent_map
    latents = model.encode(torch.from_numpy(record.features).float())
    targets = lorentz.to_boundary(lorentz.logmap0(latents, c=model.curvature), c=model.curvature)
    smallest = torch.from_numpy(record.smallest_covering())
    covered = smallest >= 0
    tangent_map[covered] = targets[smallest[covered]]
    return tangent_map


def evaluate_baseline_2d(run: Run, aggregations: tuple[str, ...] | None = None,
                         progress: bool = True) -> dict[str, dict[str, Any]]:
    """results.json contents of the 2D baseline on the test views."""
    aggregations = tuple(aggregations or (run.config.query.aggregation,))
    engine = run.query_engine()
    records = {record.name: record for record in run.mask_data.test}
    frames = run.scene.split("test")
    if not frames:
        raise InputError(f"{run.scene.root}: no test views to evaluate")
    protocols = protocols_for(engine, frames[0].camera.width, aggregations)
    prompts: dict[str, list] = {name: [] for name in aggregations}
    query_s = []
    for frame in tqdm(frames, desc="eval 2D baseline", unit="view", disable=not progress):
        if frame.name not in records:
            raise InputError(f"{run.paths.preprocess}: no test-view masks for {frame.name}; run preprocess again")
        decoded = engine.decode_view(baseline_2d_tangent_map(run, records[frame.name]))
        query_s.append(decoded.timings["traversal_s"] + decoded.timings["decoding_s"])
        for name, scored in score_view(engine, run.scene, frame, decoded, protocols).items():
            prompts[name] += scored
    timings = {"train_s": None, "query_ms_per_view": 1000 * float(np.mean(query_s))}
    return {name: results_record("2d-baseline", run.mask_data.encoder_name, protocols[name], prompts[name],
                                 timings, None, {"field_megabytes": None}) for name in aggregations}
