"""Walk fidelity: how often a point's geodesic walk names its own branch of the scene's hierarchy.

Convention: the points are labelled pixels of a synthetic scene's test views: up to `PER_REGION` pixels
drawn (seeded by `SEED` and the view) from each part region, and from each object's pixels outside its
parts. A point's branch is its part (if it lies on one) and its object. Each walk is the one `query
--pixel` prints (`walks.walk`'s sampling and per-step relevancy), scored against the scene's labels
(`walks.scene_phrases`); step 1 is the finest (at the boundary), step T the coarsest (next to the origin).
Per point, from the best label of every step:
- `steps_on_branch`: the share of its steps whose best label is its part or its object;
- `clean`: every step is on the branch and, fine to coarse, the walk never goes back from the object to
  the part (part* object*: never down, never sideways);
- `finest_is_part` (points on a part): step 1 names the part;
- `coarsest_is_object`: step T names the object.
Shares are percent over the points (steps_on_branch: over all their steps). Pixels on no object (the
room) have no hierarchy: they are counted (`background`) and not scored. `gaussian_walk_fidelity` does the
same over a field's Gaussians (their per-Gaussian features, the 3D metric's object and part of each; up
to `PER_REGION` x the views' count drawn per region, from the Gaussians the 3D metric counts).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from openhype.outputs.walks import scene_phrases, step_negatives

if TYPE_CHECKING:
    from openhype.core.data import Frame, Scene
    from openhype.query.engine import DecodedGeodesics, QueryEngine

PER_REGION = 8  # pixels drawn per labelled region and view: ~200 points a view, a fraction of a second
SEED = 0

# (pixel indices (N,) long of a frame, row * width + column) -> the points' tangent features (N, D)
TangentsOf = Callable[["Frame", torch.Tensor], torch.Tensor]


def sample_points(object_ids: np.ndarray, part_ids: np.ndarray, per_region: int, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(pixel indices (N,), object ids (N,), part ids (N,), 0 where none; background pixel count) of up to
    `per_region` pixels of every part region and of every object's pixels outside its parts, regions in id
    order. `object_ids`, `part_ids`: (H, W) int, 0 = none."""
    objects, parts = object_ids.reshape(-1), part_ids.reshape(-1)
    chosen = []
    for part in np.unique(parts[parts > 0]):
        chosen.append(rng.permutation(np.flatnonzero(parts == part))[:per_region])
    for entry in np.unique(objects[objects > 0]):
        chosen.append(rng.permutation(np.flatnonzero((objects == entry) & (parts == 0)))[:per_region])
    index = np.concatenate(chosen) if chosen else np.zeros(0, dtype=np.int64)
    return index.astype(np.int64), objects[index], parts[index], int((objects == 0).sum())


def summarise_walks(best: np.ndarray, part: np.ndarray, whole: np.ndarray) -> dict[str, Any]:
    """The shares of the module docstring from `best` (N, T) label index of every step (fine -> coarse),
    `part` (N,) the label index of each point's part (-1: on no part) and `whole` (N,) of its object."""
    points = len(best)
    if points == 0:
        return {"points": 0, "steps_on_branch": None, "clean": None, "finest_is_part": None,
                "coarsest_is_object": None}
    on_part = best == part[:, None]
    on_object = best == whole[:, None]
    on_branch = on_part | on_object
    # clean: on the branch everywhere, and no part step after an object step
    after_object = np.maximum.accumulate(on_object, axis=1)
    clean = on_branch.all(axis=1) & ~(on_part & after_object & ~on_object).any(axis=1)
    has_part = part >= 0
    return {"points": points,
            "steps_on_branch": 100.0 * float(on_branch.mean()),
            "clean": 100.0 * float(clean.mean()),
            "finest_is_part": 100.0 * float(on_part[has_part, 0].mean()) if has_part.any() else None,
            "coarsest_is_object": 100.0 * float(on_object[:, -1].mean())}


def _best_of(engine: QueryEngine, view: DecodedGeodesics, phrases: list[str]) -> np.ndarray:
    """A DecodedGeodesics of N x 1 points -> (N, T) index into `phrases` of the best phrase at every step."""
    relevancy = engine.step_relevancies(view, phrases, step_negatives(engine))[:, :, 0, :]  # (M, N, T)
    return relevancy.argmax(dim=0).cpu().numpy()


@torch.no_grad()
def best_labels(engine: QueryEngine, tangents: torch.Tensor, phrases: list[str]) -> np.ndarray:
    """(N, D) tangent features -> (N, T) index into `phrases` of the best phrase at every step, fine ->
    coarse, with the per-step relevancy `walks.walk` uses."""
    return _best_of(engine, engine.decode_view(tangents.detach().float().to(engine.device)[:, None, :]), phrases)


@torch.no_grad()
def best_decoded_labels(engine: QueryEngine, features: torch.Tensor, phrases: list[str]) -> np.ndarray:
    """(N, T, F) unit features already decoded (T points each) -> (N, T) index into `phrases` of the best
    phrase of each, scored as `best_labels` scores a walk's steps."""
    from openhype.query.engine import DecodedGeodesics

    features = features.float().to(engine.device)
    view = DecodedGeodesics(len(features), 1, features.half(), features @ engine._canonical.T, {}, None)
    return _best_of(engine, view, phrases)


def label_indices(info, phrases: list[str], objects: np.ndarray, parts: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(part label (N,), -1 on no part; object label (N,)) as indices into `phrases` of points with these
    synthetic `objects` and `parts` ids (N,) (0: none)."""
    index_of = {phrase: i for i, phrase in enumerate(phrases)}
    return (np.asarray([index_of[info.part(int(p)).label] if p else -1 for p in parts], dtype=np.int64),
            np.asarray([index_of[info.object(int(o)).label] for o in objects], dtype=np.int64))


def labelled_pixels(scene: Scene, phrases: list[str], per_region: int = PER_REGION
                    ) -> Iterator[tuple[Frame, np.ndarray, np.ndarray, np.ndarray, int]]:
    """Per test view: (frame, the sampled pixel indices (N,), their part and object labels (indices into
    `phrases`, `label_indices`), the view's room pixel count), drawn as the module docstring says."""
    info = scene.synthetic
    for view, frame in enumerate(scene.split("test")):
        object_ids, part_ids = info.load_ids(frame)
        pixels, objects, parts, room = sample_points(object_ids, part_ids, per_region,
                                                     np.random.default_rng([SEED, view]))
        yield (frame, pixels, *label_indices(info, phrases, objects, parts), room)


def _summary(best: list[np.ndarray], parts: list[np.ndarray], objects: list[np.ndarray], steps: int
             ) -> dict[str, Any]:
    """`summarise_walks` of walks gathered in pieces (possibly none)."""
    if not best:
        return summarise_walks(np.zeros((0, steps), dtype=np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64))
    return summarise_walks(np.concatenate(best), np.concatenate(parts), np.concatenate(objects))


def walk_fidelity(scene: Scene, engine: QueryEngine, tangents_of: TangentsOf, per_region: int = PER_REGION
                  ) -> dict[str, Any] | None:
    """The walk fidelity (module docstring) over the scene's test views, from the features `tangents_of`
    gives at the sampled pixels; None for a scene without synthetic labels."""
    if scene.synthetic is None:
        return None
    phrases = scene_phrases(scene)
    best, parts, objects, background = [], [], [], 0
    for frame, pixels, part_labels, object_labels, room in labelled_pixels(scene, phrases, per_region):
        background += room
        if len(pixels):
            best.append(best_labels(engine, tangents_of(frame, torch.from_numpy(pixels)), phrases))
            parts.append(part_labels)
            objects.append(object_labels)
    steps = engine.config.steps
    return {**_summary(best, parts, objects, steps), "background": background, "per_region": per_region,
            "steps": steps, "phrases": len(phrases)}


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}%"


def walks_line(walks: dict[str, Any], points: str = "labelled pixels", background: str = "room pixels") -> str:
    """One line of a walk fidelity for the console (`points`, `background`: what was walked, what was not)."""
    return (f"walks of {walks['points']} {points}: {_percent(walks['steps_on_branch'])} of the steps on the "
            f"point's branch, {_percent(walks['clean'])} clean (part -> object only); step 1 names the part "
            f"{_percent(walks['finest_is_part'])}, step {walks['steps']} the object "
            f"{_percent(walks['coarsest_is_object'])} ({walks['background']} {background} have no hierarchy)")


def gaussian_walk_fidelity(scene: Scene, engine: QueryEngine, features: torch.Tensor, object_ids: np.ndarray,
                           part_ids: np.ndarray, counted: np.ndarray, per_region: int = PER_REGION) -> dict[str, Any]:
    """The walk fidelity of a field's Gaussians: `features` (N, D) their per-Gaussian features, `object_ids`,
    `part_ids` (N,) the 3D metric's labels (0: the room, -1: a floater), `counted` (N,) bool the Gaussians
    the metric counts. Up to `per_region` x the test views' count are drawn from each region."""
    phrases = scene_phrases(scene)
    draw = per_region * max(1, len(scene.split("test")))
    objects = np.where(counted, object_ids, 0)
    parts = np.where(counted & (object_ids > 0), np.maximum(part_ids, 0), 0)
    chosen, _, _, _ = sample_points(np.maximum(objects, 0), parts, draw, np.random.default_rng(SEED))
    best, part_labels, object_labels = [], [], []
    if len(chosen):
        parts_of, objects_of = label_indices(scene.synthetic, phrases, objects[chosen], parts[chosen])
        best = [best_labels(engine, features[torch.from_numpy(chosen)], phrases)]
        part_labels, object_labels = [parts_of], [objects_of]
    background = int((counted & (object_ids <= 0)).sum())  # the room's Gaussians and floaters: no hierarchy
    return {**_summary(best, part_labels, object_labels, engine.config.steps), "background": background,
            "per_region": draw, "steps": engine.config.steps, "phrases": len(phrases)}
