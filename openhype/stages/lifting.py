"""Lifted per-Gaussian features: each Gaussian's weighted mean of the train targets it contributes to.

Convention: what is lifted is the field's final supervision (`openhype.stages.supervision.FeatureSupervision`):
every train pixel's target (its smallest covering mask's, after the consensus of views), with weight 1
where a mask covers the pixel and 0 where none does, at each train view's full resolution. The weights of
the mean are the renderer's own alpha * T (`representations.base.GaussianField.lift`): one backward pass of
the rasteriser per train view (which also gives each Gaussian's visibility), one view's targets at a time.
A Gaussian that no supervised pixel sees gets the zero vector (the origin: the root of every hierarchy) and
is counted as unseen. `gaussian_features` is the one
place that picks what a field answers per Gaussian (`query.gaussian_features`: lifted or learned) for the
export, `query --gaussians`, the viewer and the 3D metric.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import torch

from openhype.core.errors import InputError
from openhype.stages.supervision import FeatureSupervision
from representations.base import Camera, GaussianField, SceneField, has_gaussians

# a Gaussian whose largest alpha * T over the train views is below one 8-bit step changes no train pixel by one
# step of any channel: the 3D metric's `visible` count leaves these out
BARELY_VISIBLE = 1.0 / 255.0


def target_views(supervision: FeatureSupervision, cameras: dict[str, Camera]
                 ) -> Iterator[tuple[Camera, torch.Tensor, torch.Tensor]]:
    """(camera, targets (H, W, D), weight (H, W)) of every supervised train frame, in frame-name order."""
    for name in sorted(supervision.index_maps):
        index = supervision.index_maps[name]
        supervised = index >= 0
        values = supervision.targets[index.clamp_min(0)]
        yield cameras[name], values, supervised.to(values.dtype)


def seen(features: torch.Tensor) -> torch.Tensor:
    """(N,) bool of per-Gaussian features (N, D): which Gaussians have a feature of their own. The one rule for
    "seen": the lift gives a Gaussian that no supervised pixel sees the zero vector (the origin)."""
    return features.norm(dim=-1) > 0


def visibility(field: GaussianField, cameras: list[Camera]) -> torch.Tensor:
    """(N,) each Gaussian's visibility over `cameras`: its largest alpha * T over them (a running maximum of
    `field.visibility`, one view at a time)."""
    largest = torch.zeros(field.num_gaussians, device=field.device)
    for camera in cameras:
        largest = torch.maximum(largest, field.visibility(camera).to(largest.dtype))
    return largest


def lifted_visibility(field: GaussianField, cameras: list[Camera]) -> torch.Tensor:
    """(N,) the visibility the lift recorded, or, for a field lifted before it was, the same maximum over
    `cameras` (the train views)."""
    largest = field.lifted_visibility()
    return visibility(field, cameras) if largest is None else largest


def lift_targets(field: GaussianField, supervision: FeatureSupervision, cameras: dict[str, Camera]) -> dict[str, Any]:
    """Lift the supervision's targets onto the field's Gaussians and keep them in the field with each Gaussian's
    visibility over the train views (`set_lifted_features`); returns what it did: seconds, Gaussians, unseen (no
    supervised pixel sees them), barely visible (largest alpha * T below `BARELY_VISIBLE`)."""
    started = time.perf_counter()
    features, weight, largest = field.lift(target_views(supervision.to(field.device), cameras))
    field.set_lifted_features(features, weight, largest)
    return {"seconds": time.perf_counter() - started, "gaussians": int(len(weight)),
            "unseen": int((~seen(features)).sum()), "barely_visible": int((largest < BARELY_VISIBLE).sum())}


def gaussian_features(field: SceneField, source: str, where: str) -> torch.Tensor:
    """(N, D) what `field` answers per Gaussian: its lifted features or its learned ones (`source`); `InputError`
    naming `where` (the field's folder) when the field has no Gaussians or was never lifted."""
    if not has_gaussians(field):
        raise InputError(f"{where}: this field has no Gaussians (per-Gaussian features need a field kind with "
                         "them, e.g. splat)")
    if source == "learned" and not field.has_learned_features():
        raise InputError(f"{where}: its feature parameters were never trained (trained on RGB only, or brought in "
                         "from a splat file); use query.gaussian_features=lifted")
    try:
        return field.per_gaussian_features(source)
    except ValueError as error:
        raise InputError(f"{where}: {error}; train it again with --force, or --set "
                         "query.gaussian_features=learned") from None
