"""The field-training stage: the one training loop for every `SceneField`, and its orchestration.

Convention: one step renders one train frame as the field asks (`field.training_view`: a whole,
possibly down-scaled image for a splat; a ray batch for a NeRF) with the RGB loss the field names
(`SceneField.rgb_loss`: 0.8 L1 + 0.2 (1 - SSIM) or MSE). With `supervision`, the feature loss of the
supervised pixels (a per-pixel callable, e.g. `hyperbolic.losses.field_feature_loss`) is added with its
weight. Everything runs on the field's device (`train.device`). Checkpoints hold the field, the
optimiser, the step and the sampler's RNG state, so a killed run started again continues where its last
checkpoint left off.

`train_run_field` trains field NAME of a run (`RunStore.field_name`): its stamp key hashes the field's
kind and settings, the training settings but the step count (so training can be extended) and the
run's auto-encoder digest (which fixes the targets). A finished field with the same key and step count
is reused; a checkpoint with the same key resumes; replacing a finished field of other settings, or
of more steps, needs `force`.
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from openhype.core.config import Config
from openhype.core.config_loader import keyed_settings, to_dict
from openhype.core.data import Frame, Scene
from openhype.core.device import resolve_device
from openhype.core.errors import InputError
from openhype.core.latents import encode_masks
from openhype.core.mask_data import MaskData
from openhype.core.progress import progress_bar
from openhype.core.run_store import RunStore, stamp_key
from openhype.stages.image_metrics import psnr, ssim
from openhype.stages.lifting import lift_targets
from openhype.stages.supervision import FeatureSupervision, build_supervision, matched_targets, nearest_resized
from representations.base import Camera, GaussianField, RenderOutput, SceneField, has_gaussians
from representations.registry import build_field, kind_has_gaussians


def resized(image: torch.Tensor, camera: Camera) -> torch.Tensor:
    """(H, W, C) float image at the camera's resolution (area averaging)."""
    if image.shape[:2] == (camera.height, camera.width):
        return image
    return F.interpolate(image.permute(2, 0, 1)[None], size=(camera.height, camera.width),
                         mode="area")[0].permute(1, 2, 0)


def _select(values: torch.Tensor, pixels: torch.Tensor | None) -> torch.Tensor:
    """(H, W, ...) -> (H, W, ...) when pixels is None, else (P, ...)."""
    return values if pixels is None else values.reshape(-1, *values.shape[2:])[pixels]


def _l1_ssim(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return 0.8 * (predicted - target).abs().mean() + 0.2 * (1.0 - ssim(predicted, target))


# `SceneField.rgb_loss` -> the loss of one training view
RGB_LOSSES: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {"l1_ssim": _l1_ssim, "mse": F.mse_loss}


def load_images(scene: Scene, frames: list[Frame], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Frame name -> (H, W, 3) uint8 on `device`: a byte a channel, as the file holds it (200 views of 960 x 720
    hold 0.4 GB, not the 1.7 GB of float32); `as_float` makes one view's float image when a step needs it."""
    return {frame.name: torch.from_numpy(np.array(scene.load_image(frame))).to(device) for frame in frames}


def as_float(image: torch.Tensor) -> torch.Tensor:
    """(H, W, 3) uint8 -> float32 in [0, 1]."""
    return image.float() / 255.0


def _adam(field: SceneField) -> torch.optim.Adam:
    """The optimiser of every field: Adam over its parameter groups, fused (one kernel per step for all
    parameters; 2.6 vs 10 ms per step at 61k Gaussians on the CPU)."""
    return torch.optim.Adam(field.param_groups(), eps=1e-15, fused=True)


# Called with the checkpoint mapping; it holds the live tensors of the field and the optimiser, so it must
# serialise them at once (as `RunStore.save_checkpoint` does).
Checkpointer = Callable[[dict[str, Any]], None]


# Called once with the field part way through training; returns the new (K, D) target table and what it
# found (`openhype.stages.supervision.matched_targets` behind `train.consensus`).
Retargeter = Callable[[SceneField], tuple[torch.Tensor, dict[str, Any]]]


def train_field(field: SceneField, scene: Scene, steps: int, seed: int = 0,
                supervision: FeatureSupervision | None = None, progress: bool = True,
                resume: dict[str, Any] | None = None, save_checkpoint: Checkpointer | None = None,
                checkpoint_every: int = 500, retarget: Retargeter | None = None, retarget_step: int = 0,
                gaussian_anchor: float = 0.0) -> dict:
    """Optimise `field` (on its device) on the train frames of `scene` for `steps` steps, resuming from
    the checkpoint mapping `resume` when given; `save_checkpoint` receives a checkpoint every
    `checkpoint_every` steps and at the end. With `retarget`, the supervision's targets are replaced by
    what it returns before step `retarget_step` (the checkpoint keeps them). `gaussian_anchor` > 0 (a
    `GaussianField` only) adds that multiple of the per-Gaussian anchor (`anchor_loss`) to the feature
    loss. Returns the history: losses
    every step, seconds, `steps_at` (render size "WxH" -> [steps, seconds]: the schedule's cost per size), final
    step, the supervision's `final_targets` (K, D) (and `retarget`: what the retargeter reported)."""
    frames = scene.split("train")
    if not frames:
        raise ValueError("the scene has no train frames")
    anchored = gaussian_anchor > 0 and supervision is not None
    if anchored and not has_gaussians(field):
        raise ValueError(f"train_field: gaussian_anchor needs a field with Gaussians, not {type(field).__name__}")
    device = field.device
    images = load_images(scene, frames, device)
    if supervision is not None:
        supervision = supervision.to(device)
    generator = torch.Generator().manual_seed(seed)
    optimizer = _adam(field)
    history: dict = {"rgb_loss": [], "feature_loss": [], "seconds": 0.0}
    start_step = 0
    saved = resume
    if saved is not None:
        field.load_state_dict(saved["field"])
        optimizer = _adam(field)  # the field may have resized
        optimizer.load_state_dict(saved["optimizer"])
        generator.set_state(saved["generator"])
        history, start_step = copy.deepcopy(saved["history"]), saved["step"]
        if supervision is not None and "targets" in saved:
            supervision = dataclasses.replace(supervision, targets=saved["targets"].to(device))

    field.train()
    started = time.perf_counter() - history["seconds"]
    bar = progress_bar(range(start_step, steps), desc=f"train {type(field).__name__}", unit="step",
                       enabled=progress, initial=start_step, total=steps)
    for step in bar:
        if retarget is not None and supervision is not None and step == retarget_step and "retarget" not in history:
            targets, found = retarget(field)
            supervision = dataclasses.replace(supervision, targets=targets.to(device))
            history["retarget"] = {"step": step, **found}
        step_started = time.perf_counter()
        frame = frames[int(torch.randint(len(frames), (1,), generator=generator))]
        camera, pixels = field.training_view(frame.camera, step, generator)
        if supervision is None:  # RGB only: a field that can leaves its feature channels out
            out = field.render_rgb(camera, pixels)
        else:
            out = field.render(camera, pixels, feature_energy=True) if anchored else field.render(camera, pixels)
        target_rgb = _select(resized(as_float(images[frame.name]), camera), pixels)
        loss = RGB_LOSSES[field.rgb_loss](out.rgb, target_rgb)
        history["rgb_loss"].append(float(loss.detach()))
        index_map = None if supervision is None else supervision.index_maps.get(frame.name)
        if index_map is not None:
            index = _select(nearest_resized(index_map, camera), pixels)
            supervised = index >= 0
            if supervised.any():
                predicted, targets = out.feature[supervised], supervision.targets[index[supervised]]
                feature_loss = supervision.loss(predicted, targets).mean()
                if anchored:
                    feature_loss = feature_loss + gaussian_anchor * anchor_loss(out, supervised, targets).mean()
                loss = loss + supervision.weight * feature_loss
                history["feature_loss"].append(float(feature_loss.detach()))
        field.before_backward(step, out)
        loss.backward()
        field.after_backward(step, out, optimizer)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        now = time.perf_counter()
        size = f"{camera.width}x{camera.height}"  # where a schedule's time goes: steps and seconds per render size
        steps_at, seconds_at = history.setdefault("steps_at", {}).get(size, (0, 0.0))
        history["steps_at"][size] = (steps_at + 1, seconds_at + now - step_started)
        history["seconds"] = now - started
        if progress:
            postfix = {"rgb": f"{history['rgb_loss'][-1]:.4f}"}
            if history["feature_loss"]:
                postfix["feature"] = f"{history['feature_loss'][-1]:.3f}"
            bar.set_postfix(postfix, refresh=False)
        done = step + 1
        if save_checkpoint is not None and (done % checkpoint_every == 0 or done == steps):
            checkpoint = {"step": done, "field": field.state_dict(), "optimizer": optimizer.state_dict(),
                          "generator": generator.get_state(), "history": history}
            if "retarget" in history:
                checkpoint["targets"] = supervision.targets
            save_checkpoint(checkpoint)
    field.eval()
    history["final_step"] = steps
    if supervision is not None:  # the targets training ended with (merged, when retargeted); not checkpointed
        history["final_targets"] = supervision.targets
    return history


def anchor_loss(out: RenderOutput, supervised: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """(P,) the per-Gaussian anchor at the P `supervised` pixels with `targets` (P, D): sum_i w_i |f_i - t|² / D
    over the Gaussians i a pixel blends (weights w detached, as the feature channels' geometry is), from the
    render's feature energy (`SplatField.render(feature_energy=True)`), feature and opacity. Its minimiser
    over the f_i is the lift: each Gaussian's weighted mean of the targets it covers."""
    energy, feature = out.extras["feature_energy"][supervised], out.feature[supervised]
    opacity, dim = out.opacity.detach()[supervised], targets.shape[-1]
    return energy - 2.0 * (feature * targets).sum(-1) / dim + opacity * targets.pow(2).sum(-1) / dim


@torch.no_grad()
def evaluate_psnr(field: SceneField, scene: Scene, split: str = "test") -> float:
    """Mean PSNR (dB) of whole-image renders over the frames of `split`."""
    field.eval()
    values = []
    for frame in scene.split(split):
        target = torch.from_numpy(np.array(scene.load_image(frame))).float() / 255.0
        values.append(psnr(field.render(frame.camera).rgb.cpu(), target))
    return float(np.mean(values))


# ------------------------------------------------------------------------------------- the stage
def target_encoder(store: RunStore, config: Config) -> Callable[[torch.Tensor], torch.Tensor]:
    """Encoder features (M, F) -> the (M, D) targets `build_supervision` makes of them (the run's auto-encoder):
    what the consensus in feature space encodes its merged features with."""

    def encode(features: torch.Tensor) -> torch.Tensor:
        _, tangents, targets = encode_masks(store.autoencoder().to(features.device), features)
        return tangents if config.train.target == "latent" else targets

    return encode


def consensus_and_lift(store: RunStore, config: Config, field: GaussianField, mask_data: MaskData,
                       supervision: FeatureSupervision, cameras: dict[str, Camera], progress: bool = True
                       ) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """The features of a splat whose features are not trained (`train.rgb_only`, an imported splat): the
    consensus of the targets (built from the run's `mask_data`) through its depth (`train.consensus`) and the
    lift of the result onto its Gaussians. Returns what the consensus found (None without it) and what the
    lift did."""
    found = None
    if config.train.consensus == "matched":
        targets, found = matched_targets(field, list(cameras.values()), mask_data, supervision.targets,
                                         config.train, progress, target_encoder(store, config))
        supervision = dataclasses.replace(supervision, targets=targets.to(supervision.targets.device))
    return found, lift_targets(field, supervision, cameras)


# train settings that change no field: its length (so training can be extended), how often it is saved, where
# it runs
UNKEYED_SETTINGS = ("steps", "checkpoint_every", "device")
# train settings only the training loop reads (the loss, its schedule, the field's seed): a splat imported from
# a file, never trained, is the same under any of them. Every other one (the targets, the consensus) keys an
# import too, so a setting added later keys it unless it is named here.
LOOP_SETTINGS = ("feature_loss", "feature_loss_weight", "reference_radius", "consensus_at", "gaussian_anchor",
                 "rgb_only", "seed")


def keyed_train_settings(config: Config, trained: bool = True) -> dict[str, Any]:
    """The train settings a field's stamp key hashes, the one rule of every field's key: all but
    `UNKEYED_SETTINGS`, and for a field that is not trained (`trained` False: a splat imported from a file) all
    but `LOOP_SETTINGS` too."""
    left_out = UNKEYED_SETTINGS + (() if trained else LOOP_SETTINGS)
    return {k: v for k, v in keyed_settings(to_dict(config.train), "train").items() if k not in left_out}


def refuse_clip_target(config: Config) -> None:
    """`InputError` for `train.target=clip` on a splat whose feature parameters are never trained (trained on RGB
    only, or imported): the clip row is queried on the encoder features a field learns to render."""
    if config.train.target == "clip":
        raise InputError("train.target=clip: the clip row is queried on the features a field learns to render, "
                         "which a splat trained on RGB only (train.rgb_only) or imported (--from) never learns; "
                         "train it without both")


def field_key(store: RunStore, config: Config, kind: str) -> tuple[str, dict[str, str]]:
    """The stamp key of field `kind` trained under `config` (its settings and `keyed_train_settings`), and its
    inputs (the auto-encoder's digest)."""
    autoencoder = store.autoencoder_stamp()
    if autoencoder is None:
        raise InputError(f"{store.autoencoder_dir}: missing or unfinished; run `openhype train-ae {store.root}` first")
    settings = {"kind": kind, "field": to_dict(config.field.of(kind)), "train": keyed_train_settings(config),
                "scene": str(store.run_info()["scene"])}
    inputs = {"autoencoder": autoencoder.digest}
    return stamp_key(settings, inputs), inputs


def new_field(store: RunStore, config: Config, kind: str) -> SceneField:
    """A fresh field of `kind` for the run's scene (seeded by `train.seed`)."""
    torch.manual_seed(config.train.seed)
    return build_field(kind, config.field.of(kind), store.scene().scene_init())


def finished_is_current(store: RunStore, config: Config, kind: str, variant: str | None = None) -> bool:
    """Whether the run holds field `kind` (or its `variant`) finished under these settings and for
    `train.steps` steps: the one rule by which a finished field is reused as it is."""
    stamp = store.field_stamp(store.field_name(kind, variant))
    return stamp is not None and stamp.key == field_key(store, config, kind)[0] and \
        stamp.info.get("steps") == config.train.steps


def train_run_field(store: RunStore, config: Config, kind: str, variant: str | None = None,
                    progress: bool = True, force: bool = False) -> dict[str, Any]:
    """Train (resume, or reuse) field `kind` (or its ablation `variant`) with RGB + feature supervision;
    returns the summary written to train.json, with `reused`."""
    rgb_only = config.train.rgb_only
    if rgb_only and not kind_has_gaussians(kind):
        raise InputError(f"train.rgb_only: the {kind} field has no Gaussians to lift features onto (set it to false)")
    if rgb_only:
        refuse_clip_target(config)
    if config.train.gaussian_anchor > 0 and (rgb_only or not kind_has_gaussians(kind)):
        raise InputError(f"train.gaussian_anchor: the {kind} field trains no features to anchor (set it to 0)")
    name = store.field_name(kind, variant)
    steps = config.train.steps
    key, inputs = field_key(store, config, kind)
    finished = store.field_stamp(name)
    if not force and finished_is_current(store, config, kind, variant):
        store.current_field_stamp(name)
        return {**store.train_info(name), "reused": True}
    if finished is not None and not force and (finished.key != key or (finished.info.get("steps") or 0) > steps):
        what = "other settings" if finished.key != key else f"{finished.info.get('steps')} steps"
        raise InputError(f"{store.field_dir(name)}: holds a field trained under {what}; add --force to replace it "
                         "(or train with the settings it was made with)")
    device = resolve_device(config.train.device, "train.device")
    mask_data, latents = store.mask_data(), store.latents()
    supervision = build_supervision(mask_data, latents, config.train)
    field = new_field(store, config, kind).to(device)
    if field.feature_dim != supervision.targets.shape[1]:
        raise InputError(f"field.{kind}.feature_dim is {field.feature_dim}, but train.target={config.train.target} "
                         f"gives {supervision.targets.shape[1]}-dimensional targets "
                         f"(--set field.{kind}.feature_dim={supervision.targets.shape[1]})")
    resume = store.load_checkpoint(name)
    if resume is not None and (resume.get("fingerprint") != key or resume["step"] > steps):
        print(f"warning: {store.checkpoint_file(name)} was saved under other settings, targets or more steps; "
              "training from scratch", file=sys.stderr)
        resume = None
    scene = store.scene()
    cameras = {record.name: scene.frame(record.name).camera for record in mask_data.train}  # train record order
    retarget = None
    if config.train.consensus == "matched" and not rgb_only:

        def retarget(trained: SceneField) -> tuple[torch.Tensor, dict[str, Any]]:
            return matched_targets(trained, list(cameras.values()), mask_data, supervision.targets, config.train,
                                   progress, target_encoder(store, config))

    history = train_field(field, scene, steps, seed=config.train.seed, supervision=None if rgb_only else supervision,
                          progress=progress, resume=resume, checkpoint_every=config.train.checkpoint_every,
                          retarget=retarget, retarget_step=int(config.train.consensus_at * steps),
                          save_checkpoint=lambda checkpoint: store.save_checkpoint(name, {**checkpoint,
                                                                                          "fingerprint": key}),
                          gaussian_anchor=config.train.gaussian_anchor)
    lift = None
    if rgb_only:  # the consensus through the trained geometry, then the lift
        field.mark_features_untrained()
        history["retarget"], lift = consensus_and_lift(store, config, field, mask_data, supervision, cameras,
                                                       progress)
    elif has_gaussians(field):  # per-Gaussian features from the targets training ended with
        final = dataclasses.replace(supervision, targets=history.pop("final_targets"))
        lift = lift_targets(field, final, cameras)
    summary = {"kind": kind, "steps": steps, "train_s": history["seconds"], "device": str(device),
               "steps_at": {size: {"steps": count, "seconds": seconds}
                            for size, (count, seconds) in history.get("steps_at", {}).items()},
               "gaussians": field.num_gaussians if has_gaussians(field) else None,
               "rgb_only": rgb_only,
               "final_rgb_loss": history["rgb_loss"][-1] if history["rgb_loss"] else None,
               "final_feature_loss": history["feature_loss"][-1] if history["feature_loss"] else None,
               "target": config.train.target, "feature_loss": config.train.feature_loss,
               "consensus": config.train.consensus, "consensus_space": config.train.consensus_space,
               "consensus_found": history.get("retarget"), "gaussian_anchor": config.train.gaussian_anchor,
               "lift": lift}
    store.save_field(name, kind, to_dict(config.field.of(kind)), field, summary, key, inputs)
    return {**summary, "reused": False}
