"""A 3D metric on synthetic scenes: which Gaussians a prompt selects against the ones that belong to it.

Convention: the ground truth is the scene's labelled surface, back-projected from every view's depth and
object/part id maps (`ground_truth_points`); each Gaussian takes the object and part of its nearest
surface point, or none when that point is farther than `CUT_SHARE` of the scene scale (a floater) or is
the room. Every object and part label of the scene is a prompt; a Gaussian is selected when its
relevancy (`openhype.query.gaussians`, the run's aggregation) is above the protocol threshold after the
protocol's min-max normalisation; IoU over Gaussians, in percent. The features scored are the ones the
export writes (`query.gaussian_features`, `openhype.stages.lifting.gaussian_features`). Which Gaussians count is
part of the protocol: every Gaussian (`all`), those of opacity above `OPAQUE` (`opaque`: OpenGaussian's
3D protocol), and those whose largest alpha * T over the train views reaches `lifting.BARELY_VISIBLE` (`visible`:
the rest are hidden inside or behind surfaces in every train view); the normalisation runs over the Gaussians
that count. `walks` is the walk fidelity of the
opaque, lifted Gaussians (`walk_fidelity.gaussian_walk_fidelity`).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import torch

from openhype.core.config import Config
from openhype.core.errors import InputError
from openhype.core.run_store import RunStore
from openhype.outputs.protocol import summarise
from openhype.outputs.walk_fidelity import gaussian_walk_fidelity
from openhype.query.engine import engine_for, renders_language
from openhype.query.gaussians import cached_decoded_gaussians, gaussian_relevancies, selected
from openhype.stages.lifting import BARELY_VISIBLE, gaussian_features, lifted_visibility, seen
from representations.base import has_gaussians

CUT_SHARE = 0.02  # of the scene scale (half the scene box's diagonal)
OPAQUE = 0.1  # OpenGaussian scores only Gaussians of opacity above 0.1 in its 3D protocol
STRIDE = 2  # every STRIDE-th pixel of every view in both directions


@dataclasses.dataclass
class SurfacePoints:
    """positions (P, 3) world; object_ids, part_ids (P,) int (0 = room)."""

    positions: np.ndarray
    object_ids: np.ndarray
    part_ids: np.ndarray


def ground_truth_points(scene, stride: int = STRIDE) -> SurfacePoints:
    """The labelled surface seen by the scene's views: every `stride`-th pixel with a finite depth, its
    object and part id, back-projected through its camera (OpenCV: z forward, pixel centres at +0.5)."""
    if scene.synthetic is None:
        raise InputError(f"{scene.root}: --3d needs a synthetic scene (its id and depth maps)")
    positions, objects, parts = [], [], []
    for frame in scene.frames:
        depth = scene.synthetic.load_depth(frame)[::stride, ::stride]
        object_ids, part_ids = (ids[::stride, ::stride] for ids in scene.synthetic.load_ids(frame))
        rows, cols = np.nonzero(np.isfinite(depth))
        camera = frame.camera
        pixels = torch.from_numpy((rows * stride) * camera.width + cols * stride)
        z = torch.from_numpy(depth[rows, cols].astype(np.float64))
        positions.append(camera.points_at_depth(z, pixels).numpy())
        objects.append(object_ids[rows, cols])
        parts.append(part_ids[rows, cols])
    return SurfacePoints(np.concatenate(positions), np.concatenate(objects), np.concatenate(parts))


def gaussian_membership(means: np.ndarray, surface: SurfacePoints, cut: float) -> tuple[np.ndarray, np.ndarray]:
    """(object_ids, part_ids) (N,) of Gaussians at `means` (N, 3): those of the nearest surface point,
    -1 beyond `cut` (world units)."""
    from scipy.spatial import cKDTree

    distance, nearest = cKDTree(surface.positions).query(means, k=1)
    far = distance > cut
    object_ids = np.where(far, -1, surface.object_ids[nearest])
    part_ids = np.where(far, -1, surface.part_ids[nearest])
    return object_ids, part_ids


def gaussian_truth(scene, gaussians, surface: SurfacePoints | None = None
                   ) -> tuple[np.ndarray, np.ndarray, dict[int, int]]:
    """A synthetic scene's ground truth of the Gaussians, as the 3D metric assigns it: object ids (N,), part ids
    (N,) (0: the room, -1: beyond the cut) and each part's object; `surface`: its labelled surface, when made."""
    surface = ground_truth_points(scene) if surface is None else surface
    object_ids, part_ids = gaussian_membership(gaussians.means.double().numpy(), surface,
                                               CUT_SHARE * scene.scene_init().scene_scale)
    return object_ids, part_ids, {part.id: part.object_id for part in scene.synthetic.parts}


def scene_prompts(scene) -> list[tuple[str, str, int]]:
    """(label, kind, id) of every object and part of a synthetic scene."""
    info = scene.synthetic
    return [(o.label, "object", o.id) for o in info.objects] + [(p.label, "part", p.id) for p in info.parts]


def score_gaussians(relevancies: torch.Tensor, prompts: list[tuple[str, str, int]], object_ids: np.ndarray,
                    part_ids: np.ndarray, threshold: float) -> dict[str, Any]:
    """{"summary", "prompts"} of the (M, N) relevancies of `prompts` on N Gaussians with ground-truth ids (N,)."""
    scored = []
    for (label, prompt_kind, region), relevancy in zip(prompts, relevancies):
        truth = (object_ids if prompt_kind == "object" else part_ids) == region
        chosen = selected(relevancy, threshold).numpy()
        union = np.logical_or(truth, chosen).sum()
        iou = 0.0 if union == 0 else 100.0 * float(np.logical_and(truth, chosen).sum()) / float(union)
        scored.append({"prompt": label, "kind": prompt_kind, "iou": iou, "gaussians": int(truth.sum()),
                       "selected": int(chosen.sum())})
    summary = {group: {k: v for k, v in values.items() if k != "acc"}
               for group, values in summarise([{**p, "hit": False} for p in scored]).items()}
    return {"summary": summary, "prompts": scored}


def evaluate_3d(store: RunStore, config: Config, kind: str) -> dict[str, Any]:
    """The `3d` entry of results.json for the field `kind` (one with Gaussians): per prompt the IoU of the
    selected Gaussians against the ones that belong to it, and the means per kind; `summary` and `prompts`
    over all Gaussians, `opaque` the same over those of opacity above `OPAQUE`."""
    scene = store.scene()
    surface = ground_truth_points(scene)
    engine = engine_for(store, config.query)
    field = store.load_field(kind, engine.device)
    if not has_gaussians(field):
        raise InputError(f"--3d: the {kind} field has no Gaussians (the 3D metric scores Gaussians)")
    if renders_language(store, kind):
        raise InputError(f"--3d: the {kind} field renders encoder features (train.target=clip); the 3D metric "
                         "walks hyperbolic geodesics")
    features = gaussian_features(field, config.query.gaussian_features, str(store.field_dir(kind)))
    splat = field.to_gaussians(features)
    cut = CUT_SHARE * scene.scene_init().scene_scale
    object_ids, part_ids, _ = gaussian_truth(scene, splat, surface)
    opaque = (torch.sigmoid(splat.opacity_logits) > OPAQUE).numpy()
    started = time.perf_counter()
    gaussians = cached_decoded_gaussians(store, kind, field, engine, write=False)  # the Gaussian path's, if cached
    prompts = scene_prompts(scene)
    relevancies = gaussian_relevancies(engine, gaussians, [label for label, _, _ in prompts]).cpu()
    seconds = time.perf_counter() - started
    every = score_gaussians(relevancies, prompts, object_ids, part_ids, config.query.threshold)
    opaque_only = score_gaussians(relevancies[:, torch.from_numpy(opaque)], prompts, object_ids[opaque],
                                  part_ids[opaque], config.query.threshold)
    largest = lifted_visibility(field, [frame.camera for frame in scene.split("train")])
    visible = (largest >= BARELY_VISIBLE).cpu().numpy()
    visible_only = score_gaussians(relevancies[:, torch.from_numpy(visible)], prompts, object_ids[visible],
                                   part_ids[visible], config.query.threshold)
    lifted = seen(features).cpu().numpy()
    walks = gaussian_walk_fidelity(scene, engine, features, object_ids, part_ids, opaque & lifted)
    return {**every, "opaque": {**opaque_only, "gaussians": int(opaque.sum())},
            "visible": {**visible_only, "gaussians": int(visible.sum())}, "walks": walks,
            "gaussians": int(len(splat)), "gaussians_on_the_surface": int((object_ids >= 0).sum()),
            "features": config.query.gaussian_features, "query_s": seconds,
            "ground_truth": f"nearest of {len(surface.positions)} labelled surface points back-projected from "
                            f"every view (stride {STRIDE}); none beyond {CUT_SHARE} x scene scale = {cut:.4f}",
            "counted": f"summary: every Gaussian; opaque: the Gaussians of opacity > {OPAQUE} (OpenGaussian's rule); "
                       f"visible: those whose largest alpha * T over the train views is >= {BARELY_VISIBLE:.4f} "
                       "(1/255, the rest change no train pixel by an 8-bit step; ReLaGS prunes by this weight)",
            "selection": f"normalised relevancy > {config.query.threshold} (min-max over the Gaussians counted, "
                         "x2 - 1, clip)"}
