"""The one training loop for every `SceneField`.

Convention: one step renders one train frame as the field asks (`field.training_view`: a whole,
possibly down-scaled image for a splat; a ray batch for a NeRF). The RGB loss is 0.8 L1 + 0.2 (1 - SSIM)
on whole images (3DGS) and MSE on ray batches (NeRF). With `supervision`, the feature loss of the
supervised pixels (a per-pixel callable, e.g. `hyperbolic.losses.field_feature_loss`) is added with its
weight. Checkpoints hold the field, the optimiser, the step and the sampler's RNG state, so a killed run
started again continues where its last checkpoint left off.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.nn import functional as F
from tqdm.auto import tqdm

from openhype.data import Frame, Scene
from openhype.image_metrics import psnr, ssim
from representations.base import Camera, SceneField

PixelLoss = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (P, D), (P, D) -> (P,)


@dataclasses.dataclass
class FeatureSupervision:
    """Per-pixel feature targets of the train frames.

    targets: (K, D) target tangent vectors (one per mask); index_maps: frame name -> (H, W) long index
    into `targets`, -1 where no mask covers the pixel (not supervised); loss: per-pixel loss.
    """

    targets: torch.Tensor
    index_maps: dict[str, torch.Tensor]
    loss: PixelLoss
    weight: float = 1.0


def _resized(image: torch.Tensor, camera: Camera) -> torch.Tensor:
    """(H, W, C) float image at the camera's resolution (area averaging)."""
    if image.shape[:2] == (camera.height, camera.width):
        return image
    return F.interpolate(image.permute(2, 0, 1)[None], size=(camera.height, camera.width),
                         mode="area")[0].permute(1, 2, 0)


def _resized_index(index_map: torch.Tensor, camera: Camera) -> torch.Tensor:
    """(H, W) index map sampled at the pixel centres of the camera's resolution (nearest)."""
    height, width = index_map.shape
    if (height, width) == (camera.height, camera.width):
        return index_map
    rows = ((torch.arange(camera.height) + 0.5) * height / camera.height).long().clamp_max(height - 1)
    cols = ((torch.arange(camera.width) + 0.5) * width / camera.width).long().clamp_max(width - 1)
    return index_map[rows[:, None], cols[None, :]]


def _select(values: torch.Tensor, pixels: torch.Tensor | None) -> torch.Tensor:
    """(H, W, ...) -> (H, W, ...) when pixels is None, else (P, ...)."""
    return values if pixels is None else values.reshape(-1, *values.shape[2:])[pixels]


def rgb_loss(predicted: torch.Tensor, target: torch.Tensor, whole_image: bool) -> torch.Tensor:
    if whole_image:
        return 0.8 * (predicted - target).abs().mean() + 0.2 * (1.0 - ssim(predicted, target))
    return F.mse_loss(predicted, target)


def load_images(scene: Scene, frames: list[Frame]) -> dict[str, torch.Tensor]:
    """Frame name -> (H, W, 3) float32 in [0, 1]."""
    return {frame.name: torch.from_numpy(np.array(scene.load_image(frame))).float() / 255.0 for frame in frames}


def _save_checkpoint(path: Path, field: SceneField, optimizer: torch.optim.Optimizer, step: int,
                     generator: torch.Generator, history: dict, fingerprint: str | None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    torch.save({"step": step, "field": field.state_dict(), "optimizer": optimizer.state_dict(),
                "generator": generator.get_state(), "history": history, "fingerprint": fingerprint}, temporary)
    temporary.replace(path)


def train_field(field: SceneField, scene: Scene, steps: int, seed: int = 0,
                supervision: FeatureSupervision | None = None, progress: bool = True,
                checkpoint_path: str | Path | None = None, checkpoint_every: int = 500,
                fingerprint: str | None = None) -> dict:
    """Optimise `field` on the train frames of `scene` for `steps` steps (resuming from
    `checkpoint_path` when it exists and was saved under the same `fingerprint` of the settings and
    targets; a checkpoint of other settings is ignored, with a warning). Returns the history: losses
    every step, seconds, final step."""
    frames = scene.split("train")
    if not frames:
        raise ValueError("the scene has no train frames")
    images = load_images(scene, frames)
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.Adam(field.param_groups(), eps=1e-15)
    history: dict = {"rgb_loss": [], "feature_loss": [], "seconds": 0.0}
    start_step = 0
    checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
    saved = None
    if checkpoint_path is not None and checkpoint_path.exists():
        saved = torch.load(checkpoint_path, map_location="cpu", weights_only=False)
        if saved.get("fingerprint") != fingerprint:
            print(f"warning: {checkpoint_path} was saved under other settings or targets; training from scratch",
                  file=sys.stderr)
            saved = None
    if saved is not None:
        field.load_state_dict(saved["field"])
        optimizer = torch.optim.Adam(field.param_groups(), eps=1e-15)  # the field may have resized
        optimizer.load_state_dict(saved["optimizer"])
        generator.set_state(saved["generator"])
        history, start_step = saved["history"], saved["step"]

    field.train()
    started = time.perf_counter() - history["seconds"]
    bar = tqdm(range(start_step, steps), desc=f"train {type(field).__name__}", unit="step",
               disable=not progress, initial=start_step, total=steps)
    for step in bar:
        frame = frames[int(torch.randint(len(frames), (1,), generator=generator))]
        camera, pixels = field.training_view(frame.camera, step, generator)
        out = field.render(camera, pixels)
        target_rgb = _select(_resized(images[frame.name], camera), pixels)
        loss = rgb_loss(out.rgb, target_rgb, whole_image=pixels is None)
        history["rgb_loss"].append(float(loss.detach()))
        index_map = None if supervision is None else supervision.index_maps.get(frame.name)
        if index_map is not None:
            index = _select(_resized_index(index_map, camera), pixels)
            supervised = index >= 0
            if supervised.any():
                predicted = out.feature[supervised]
                feature_loss = supervision.loss(predicted, supervision.targets[index[supervised]]).mean()
                loss = loss + supervision.weight * feature_loss
                history["feature_loss"].append(float(feature_loss.detach()))
        field.before_backward(step, out)
        loss.backward()
        field.after_backward(step, out, optimizer)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        history["seconds"] = time.perf_counter() - started
        if progress:
            postfix = {"rgb": f"{history['rgb_loss'][-1]:.4f}"}
            if history["feature_loss"]:
                postfix["feature"] = f"{history['feature_loss'][-1]:.3f}"
            bar.set_postfix(postfix)
        done = step + 1
        if checkpoint_path is not None and (done % checkpoint_every == 0 or done == steps):
            _save_checkpoint(checkpoint_path, field, optimizer, done, generator, history, fingerprint)
    field.eval()
    history["final_step"] = steps
    return history


@torch.no_grad()
def evaluate_psnr(field: SceneField, scene: Scene, split: str = "test") -> float:
    """Mean PSNR (dB) of whole-image renders over the frames of `split`."""
    field.eval()
    values = []
    for frame in scene.split(split):
        target = torch.from_numpy(np.array(scene.load_image(frame))).float() / 255.0
        values.append(psnr(field.render(frame.camera).rgb, target))
    return float(np.mean(values))
