"""Which masks of different views show the same 3D region: masks matched through the field's depth.

Convention: a view is its `Camera`, its rendered depth `(H, W)` (camera z, 0 where nothing is hit; see
`representations.base`) and its M masks (nested masks allowed), kept as bits per pixel (`ViewGeometry.of`:
(H*W, ceil(M/8)) uint8, an eighth of the (M, H, W) bool stack). Masks are numbered globally, view by view in
the order given (the order of `openhype.core.latents.MaskLatents` rows when the views are the train
records). Mask m of view u and mask n of view v match when, of the pixels of each that the other view sees
(back-projected by its own depth, projected into the other view, and within `depth_tolerance` of that view's
depth there), at least `min_overlap` fall inside the other mask, and each is the other's best such mask in
that view. Nesting is what the symmetric test handles: a part and the object that contains it overlap fully
one way only.
Which views are compared: every pair, or with `neighbours` = k each view against the k views that see most of
it and it of them (`nearest_pairs`: the smaller of the two shares of `PROBES` probe pixels each way), so the
pairs and the time grow linearly with the views (V * k pairs at most, against V (V - 1) / 2). Matches chain
into `tracks` (one region's masks, at most one per view), so a region seen by many views gathers them all
although each view was compared with its nearest only.
Every pixel with depth is a sample, and every compared pair costs two (M_u, P) x (P, M_v) products: pass views
at a reduced resolution to bound the work. Memory: the views' depth and mask bits (H * W * (4 + ceil(M/8))
bytes a view); one pair's samples at a time.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from openhype.core.config import TrainConfig
from openhype.core.progress import progress_bar
from representations.base import Camera

MIN_VISIBLE_SAMPLES = 8  # a mask with fewer samples seen by the other view is not matched there
PROBES = 512  # pixels of a view (evenly spread over its pixels with depth) that choose its nearest views


@dataclasses.dataclass
class ViewGeometry:
    """What matching needs of one view: camera, depth (H, W) and its `count` masks as bits per pixel,
    `mask_bits` (H * W, ceil(count / 8)) uint8 (numpy's packbits order: mask k is bit 7 - k % 8 of byte k // 8)."""

    camera: Camera
    depth: torch.Tensor
    mask_bits: np.ndarray
    count: int

    @classmethod
    def of(cls, camera: Camera, depth: torch.Tensor, masks: torch.Tensor | np.ndarray) -> ViewGeometry:
        """From the masks (M, H, W) bool."""
        masks = np.asarray(masks, dtype=bool)
        if len(masks) == 0:
            return cls(camera, depth, np.zeros((int(depth.numel()), 0), dtype=np.uint8), 0)
        return cls(camera, depth, np.packbits(masks.reshape(len(masks), -1), axis=0).T.copy(), len(masks))

    def membership(self, pixels: torch.Tensor) -> torch.Tensor:
        """(M, P) float32: which masks hold each of the flat `pixels` (P,)."""
        rows = self.mask_bits[pixels.numpy()]
        return torch.from_numpy(np.unpackbits(rows, axis=1, count=self.count).T.astype(np.float32))


@dataclasses.dataclass
class _Samples:
    """A view's samples (its pixels with depth): world points (P, 3) and the (M, P) float mask membership."""

    points: torch.Tensor
    membership: torch.Tensor


def _sample_points(view: ViewGeometry) -> tuple[torch.Tensor, torch.Tensor]:
    """The flat pixels with depth (P,) and their world points (P, 3) float64."""
    depth = view.depth.reshape(-1)
    pixels = torch.nonzero(depth > 0)[:, 0]
    return pixels, view.camera.points_at_depth(depth[pixels].double(), pixels)


def _samples(view: ViewGeometry) -> _Samples:
    pixels, points = _sample_points(view)
    return _Samples(points, view.membership(pixels))


def _seen_by(points: torch.Tensor, view: ViewGeometry, depth_tolerance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Which of `points` (P, 3) `view` sees (P,) bool, and the flat pixel each lands on (P_seen,)."""
    camera = view.camera
    world_to_camera = camera.world_to_camera.double()
    local = points @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    z = local[:, 2]
    in_front = z > 1e-9
    safe_z = torch.where(in_front, z, torch.ones_like(z))
    cols = torch.floor(local[:, 0] / safe_z * camera.fx + camera.cx)
    rows = torch.floor(local[:, 1] / safe_z * camera.fy + camera.cy)
    inside = in_front & (cols >= 0) & (cols < camera.width) & (rows >= 0) & (rows < camera.height)
    pixel = (rows.clamp(0, camera.height - 1) * camera.width + cols.clamp(0, camera.width - 1)).long()
    surface = view.depth.reshape(-1)[pixel].double()
    seen = inside & (surface > 0) & ((surface - z).abs() <= depth_tolerance * z)
    return seen, pixel[seen]


def _coverage(source: _Samples, target: ViewGeometry, depth_tolerance: float) -> torch.Tensor:
    """(M_s, M_t) share of each source mask's seen samples inside each target mask; 0 for a source mask of
    which the target view sees fewer than `MIN_VISIBLE_SAMPLES` samples."""
    seen, pixel = _seen_by(source.points, target, depth_tolerance)
    membership = source.membership[:, seen]
    inside = target.membership(pixel)
    counts = membership.sum(1)
    coverage = (membership @ inside.T) / counts.clamp_min(1)[:, None]
    return coverage * (counts >= MIN_VISIBLE_SAMPLES)[:, None]


def view_overlaps(views: list[ViewGeometry], depth_tolerance: float = TrainConfig.consensus_depth_tolerance
                  ) -> torch.Tensor:
    """(V, V) the share of view u's `PROBES` probe pixels that view v sees (row u, column v; 0 on the
    diagonal): one projection of every view's probes into each view, V * PROBES points a view."""
    probes, owner = [], []
    for u, view in enumerate(views):
        _, points = _sample_points(view)
        chosen = torch.linspace(0, len(points) - 1, min(PROBES, len(points))).round().long()
        probes.append(points[chosen])
        owner.append(torch.full((len(chosen),), u, dtype=torch.long))
    points, owner = torch.cat(probes), torch.cat(owner)
    totals = torch.bincount(owner, minlength=len(views)).double().clamp_min(1)
    shares = torch.zeros(len(views), len(views), dtype=torch.float64)
    for v, view in enumerate(views):
        seen, _ = _seen_by(points, view, depth_tolerance)
        shares[:, v] = torch.bincount(owner[seen], minlength=len(views)).double() / totals
    return shares.fill_diagonal_(0.0)


def nearest_pairs(views: list[ViewGeometry], neighbours: int,
                  depth_tolerance: float = TrainConfig.consensus_depth_tolerance) -> list[tuple[int, int]]:
    """The pairs (u, v), u < v, in which v is one of u's `neighbours` nearest views or u one of v's: the views
    of the largest mutual overlap (the smaller of `view_overlaps`' two shares), none that sees nothing of it."""
    overlaps = view_overlaps(views, depth_tolerance)
    mutual = torch.minimum(overlaps, overlaps.T)
    chosen = set()
    for u in range(len(views)):
        order = torch.argsort(mutual[u], descending=True, stable=True)[:neighbours]
        chosen.update((min(u, int(v)), max(u, int(v))) for v in order if mutual[u, v] > 0)
    return sorted(chosen)


def scored_matches(views: list[ViewGeometry], min_overlap: float = TrainConfig.consensus_overlap,
                   depth_tolerance: float = TrainConfig.consensus_depth_tolerance,
                   neighbours: int = TrainConfig.consensus_neighbours, progress: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(E, 2) int64 pairs of global mask indices (i < j) that show the same region (module docstring) and their
    (E,) float64 symmetric overlaps, over every pair of views (`neighbours` 0, or at least V - 1) or each view's
    `neighbours` nearest; the defaults are the training's (`train.consensus_overlap`,
    `train.consensus_depth_tolerance`, `train.consensus_neighbours`)."""
    offsets = np.cumsum([0] + [view.count for view in views])
    if 0 < neighbours < len(views) - 1:
        pairs = nearest_pairs(views, neighbours, depth_tolerance)
    else:
        pairs = [(u, v) for u in range(len(views)) for v in range(u + 1, len(views))]
    pairs = [(u, v) for u, v in pairs if views[u].count and views[v].count]
    edges, scores, held = [], [], (None, None)  # the pairs come sorted by u: u's samples are made once
    for u, v in progress_bar(pairs, desc="match masks", unit="pair", enabled=progress):
        if held[0] != u:
            held = (u, _samples(views[u]))
        mine, theirs = held[1], _samples(views[v])
        score = torch.minimum(_coverage(mine, views[v], depth_tolerance),
                              _coverage(theirs, views[u], depth_tolerance).T)  # (M_u, M_v)
        best_in_v, best_in_u = score.argmax(1), score.argmax(0)
        rows = torch.arange(len(score))
        mutual = (best_in_u[best_in_v] == rows) & (score[rows, best_in_v] >= min_overlap)
        for m in rows[mutual].tolist():
            edges.append((offsets[u] + m, offsets[v] + int(best_in_v[m])))
            scores.append(float(score[m, best_in_v[m]]))
    return np.asarray(edges, dtype=np.int64).reshape(-1, 2), np.asarray(scores, dtype=np.float64)


def tracks(edges: np.ndarray, scores: np.ndarray, view_of: np.ndarray) -> np.ndarray:
    """(K,) int64 track of each of K masks (`view_of` (K,): the view of each): the masks that matches chain
    into one region, at most one per view. Matches join their tracks strongest first (`scores` (E,)), and one
    that would put two masks of one view in a track is skipped: a region shows once in a view, so such a
    chain runs through a wrong match (a part matched to its object, say). As a structure-from-motion
    pipeline builds feature tracks; a mask without matches is a track of its own. Tracks are numbered by
    their first mask."""
    parent = np.arange(len(view_of))
    views_of = {k: {int(view)} for k, view in enumerate(view_of)}

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = int(parent[k])
        return k

    for e in np.argsort(-np.asarray(scores), kind="stable"):
        a, b = root(int(edges[e, 0])), root(int(edges[e, 1]))
        if a == b or views_of[a] & views_of[b]:
            continue
        if len(views_of[a]) < len(views_of[b]):
            a, b = b, a
        parent[b] = a
        views_of[a] |= views_of.pop(b)
    roots = np.array([root(k) for k in range(len(view_of))], dtype=np.int64)
    return np.unique(roots, return_inverse=True)[1].astype(np.int64)


MEDIAN_ITERATIONS = 20  # Weiszfeld steps; the direction moves less than 1e-4 rad after ~10 on the demo
MEDIAN_FLOOR = 1e-3  # chordal distance below which a target counts as at the median (Weiszfeld's weight cap)


def _average_directions(units: torch.Tensor, member: torch.Tensor, owner: torch.Tensor, owners: int,
                        prior: torch.Tensor, average: str) -> tuple[torch.Tensor, torch.Tensor]:
    """(owners, D) the average direction of each owner's members (rows `member` of `units` (K, D), weighed by
    `prior`, one entry per (member, owner) pair) and (owners,) whether it is defined (it does not cancel)."""

    def weighted_direction(weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sums = units.new_zeros(owners, units.shape[1]).index_add_(0, owner, weights[:, None] * units[member])
        length = sums.norm(dim=-1, keepdim=True)
        return sums / length.clamp_min(1e-12), length[:, 0] > 1e-6

    direction, defined = weighted_direction(prior)
    if average == "median":
        for _ in range(MEDIAN_ITERATIONS):
            distance = (units[member] - direction[owner]).norm(dim=-1)
            direction, defined = weighted_direction(prior / distance.clamp_min(MEDIAN_FLOOR))
    return direction, defined


def _check_average(average: str) -> None:
    if average not in ("mean", "median"):
        raise ValueError(f"average: {average!r} is not mean or median")


def consensus_targets(targets: torch.Tensor, edges: np.ndarray, average: str = "mean",
                      weights: torch.Tensor | None = None) -> torch.Tensor:
    """(K, D) targets -> (K, D): each target's direction replaced by the average unit direction of itself
    and the targets it matches (`edges` (E, 2)), its norm kept. `average` is "mean" (the normalised sum)
    or "median" (the geometric median of the unit vectors, by Weiszfeld's iteration from the mean: robust
    to a minority of views whose targets point elsewhere). `weights` (K,) > 0 weighs each target in every
    average it joins (None: all equal). A target without matches is unchanged; an average that cancels to
    (near) zero keeps the target's own direction. Memory: (K + 2E) x D."""
    _check_average(average)
    units = torch.nn.functional.normalize(targets.double(), dim=-1)
    # every (member, mask) pair of each mask's set: itself and its matches, both ways
    loops = torch.arange(len(units))
    pairs = torch.from_numpy(np.asarray(edges, dtype=np.int64).reshape(-1, 2))
    member = torch.cat([loops, pairs[:, 1], pairs[:, 0]])
    owner = torch.cat([loops, pairs[:, 0], pairs[:, 1]])
    prior = torch.ones(len(member), dtype=units.dtype) if weights is None else \
        torch.as_tensor(weights, dtype=units.dtype)[member]
    direction, defined = _average_directions(units, member, owner, len(units), prior, average)
    direction = torch.where(defined[:, None], direction, units)
    return (direction * targets.double().norm(dim=-1, keepdim=True)).to(targets.dtype)


def track_targets(targets: torch.Tensor, labels: np.ndarray, average: str = "mean",
                  weights: torch.Tensor | None = None) -> torch.Tensor:
    """(K, D) targets -> (K, D): each target's direction replaced by the average unit direction of its track's
    (`labels` (K,), from `tracks`), its norm kept; `average` and `weights` as `consensus_targets`, which gives
    the same over every pair of a track's masks. Memory: K x D, however long the tracks."""
    _check_average(average)
    units = torch.nn.functional.normalize(targets.double(), dim=-1)
    owner = torch.as_tensor(np.asarray(labels, dtype=np.int64))
    prior = torch.ones(len(units), dtype=units.dtype) if weights is None else \
        torch.as_tensor(weights, dtype=units.dtype)
    count = int(owner.max()) + 1 if len(owner) else 0
    direction, defined = _average_directions(units, torch.arange(len(units)), owner, count, prior, average)
    direction = torch.where(defined[owner][:, None], direction[owner], units)
    return (direction * targets.double().norm(dim=-1, keepdim=True)).to(targets.dtype)
