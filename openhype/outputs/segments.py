"""A prompt-free hierarchical segmentation of a field's Gaussians from their features: a part -> object tree.

Convention: the Gaussians counted are those with a feature (lifted: seen by a train view) and an opacity
above `evaluation3d.OPAQUE`; every other Gaussian is in no segment (-1) at every level. Their feature
directions (the per-Gaussian features of `query.gaussian_features`, unit length) are clustered by one
average-linkage dendrogram of cosine distances, built over a seeded sample of `SAMPLE` of them, grown (to
at most `SAMPLE_MAX`) until every counted Gaussian lies within the level-0 cut of a sampled one
(`covering_sample`); every counted Gaussian joins the clusters of its nearest sampled one. Level 0 (the
coarsest, objects) cuts the dendrogram at the median cosine distance between sibling train masks' targets
(masks with one parent in a view's mask tree). Level 1 (parts) splits every level-0 segment by k-means into
as many parts as a train mask with children has (the median count), on its Gaussians' directions projected
onto the segment's `PART_DIMS` leading principal directions, each scaled to unit spread: sibling parts differ in
directions of small spread, which cosine distances drown in the few directions of the largest spread.
Both rules read the run's own masks, no prompt and no ground truth, and every level-1 segment lies inside
one level-0 segment. (`benchmarks/bench_segments.py` also cuts the dendrogram at the median distance
between a mask's target and its parent's, the earlier part level, and into given numbers of segments.)
Segment ids are per level, 0 .. K-1 in order of each segment's first Gaussian. A node's labels are the
phrases (the scene's labels, or the user's) whose relevancy, averaged over its Gaussians, is highest, the
relevancy aggregated over its level's share of the geodesic (`level_span`: the steps split into as many
equal spans as the tree has levels, level 0 the coarsest span): an object is named where a walk names
objects, near the origin, a part near the boundary.

The metric against the ground truth (synthetic scenes; each Gaussian's object and part are the 3D
metric's, `evaluation3d.gaussian_membership`): for every ground-truth object the best IoU, over the
counted Gaussians, of a level-0 segment, and for every part of a level-1 segment; recall at IoU 0.5; and
the share of parts whose matched segment lies under their object's matched segment; and the share of
objects and of parts whose matched segment's first label is their own (`naming_metric`). The geometry-only
baseline clusters the same Gaussians by position and colour (standardised) with the same linkage, cut
into as many segments per level as the feature tree has.
"""

from __future__ import annotations

import collections
import dataclasses
import warnings
from typing import Any

import numpy as np
import torch

from openhype.core.errors import InputError
from openhype.stages.lifting import seen

SAMPLE = 6000  # Gaussians drawn for the dendrogram: average linkage is quadratic in memory (6000: 0.14 GB)
SAMPLE_MAX = 9000  # ... with those added to cover every region (`covering_sample`): 0.32 GB
COVER_DRAW = 1000  # uncovered Gaussians added per round
QUERY_BLOCK = 262_144  # Gaussians looked up in the sample's tree at a time
SEED = 0
PART_DIMS = 12  # chosen from 4, 8, 12, 16 on the room's compare runs; docs/results/segments.md reports the unseen scene
RESTARTS = 10  # k-means runs from seeded greedy k-means++ starts (scikit-learn's n_init); the best is kept
KMEANS_SAMPLE = 50_000  # Gaussians a segment's k-means fits on (the synthetic scenes' largest: 31,000)


@dataclasses.dataclass
class SegmentLevels:
    """segments: per level (0 = coarsest) an (N,) int array, the segment of every Gaussian (-1: none);
    counted (N,) bool; cuts: the dendrogram height of each level (cosine distance; None when cut by
    count or split by k-means)."""

    segments: list[np.ndarray]
    counted: np.ndarray
    cuts: list[float | None]

    @property
    def counts(self) -> list[int]:
        """The number of segments of each level."""
        return [int(segments.max(initial=-1)) + 1 for segments in self.segments]


def _unit_rows(values: np.ndarray) -> np.ndarray:
    """(M, F) rows scaled to unit length (zero rows stay zero)."""
    return values / np.maximum(np.linalg.norm(values, axis=1, keepdims=True), 1e-12)


def level_cuts(targets: np.ndarray, parents_of: list[list[list[int]]], offsets: np.ndarray) -> list[float]:
    """[sibling cut, child-parent cut]: the median cosine distances between the targets (M, D) of sibling
    train masks and of a mask and its parent. `parents_of[image][mask]` lists a mask's parents (smallest
    first) in image `image`, whose masks are the rows offsets[image]:offsets[image + 1]."""
    unit = _unit_rows(targets)
    siblings, parent = [], []
    for image, parents in enumerate(parents_of):
        rows = unit[offsets[image]:offsets[image + 1]]
        children: dict[int, list[int]] = {}
        for mask, own in enumerate(parents):
            if own:
                parent.append(1.0 - float(rows[mask] @ rows[own[0]]))
                children.setdefault(own[0], []).append(mask)
        for group in children.values():
            block = rows[group] @ rows[group].T
            siblings += (1.0 - block[np.triu_indices(len(group), 1)]).tolist()
    if not siblings or not parent:
        raise InputError("segment: the run's train masks form no parent-child trees (every mask stands alone), "
                         "so there is no level to cut at")
    return [float(np.median(siblings)), float(np.median(parent))]


def parts_per_parent(parents_of: list[list[list[int]]]) -> int:
    """The median number of children of a train mask that has children (at least 2); `parents_of` as for
    `level_cuts`."""
    children = [collections.Counter(own[0] for own in parents if own) for parents in parents_of]
    counts = [count for image in children for count in image.values()]
    if not counts:
        raise InputError("segment: the run's train masks form no parent-child trees (every mask stands alone), "
                         "so there is no level to cut at")
    return max(2, int(round(float(np.median(counts)))))


def covering_sample(points: np.ndarray, radius: float | None, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(sample indices, each point's nearest sampled one) of (M, F) points: a seeded draw of `SAMPLE`, then, while
    some points lie farther than `radius` (Euclidean) from every sampled one and the sample is under
    `SAMPLE_MAX`, up to `COVER_DRAW` of them drawn and added: a region too small for the draw to reach (a small
    object among millions of Gaussians) gets its own samples. `radius` None: the draw alone."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    sample = rng.choice(len(points), size=min(SAMPLE, len(points)), replace=False)
    while True:
        tree = cKDTree(points[sample])
        distance, nearest = np.empty(len(points)), np.empty(len(points), dtype=np.int64)
        for start in range(0, len(points), QUERY_BLOCK):  # the tree queries in float64: a block at a time
            block = slice(start, start + QUERY_BLOCK)
            distance[block], nearest[block] = tree.query(points[block], k=1)
        far = np.flatnonzero(distance > radius) if radius is not None else np.zeros(0, dtype=np.int64)
        room = SAMPLE_MAX - len(sample)
        if not len(far) or room <= 0:
            return sample, nearest
        sample = np.concatenate([sample, far[rng.choice(len(far), size=min(len(far), COVER_DRAW, room),
                                                        replace=False)]])


def _dendrogram_levels(points: np.ndarray, metric: str, cuts: list[float], counts: list[int],
                       seed: int, cover: float | None = None) -> list[np.ndarray]:
    """(M, F) points -> per level (M,) cluster ids: one average-linkage dendrogram over a sample (covering every
    point within `cover`, `covering_sample`), cut at each of the heights `cuts`, then into each of `counts`
    clusters; every point takes the clusters of its nearest sampled one."""
    from scipy.cluster.hierarchy import fcluster, linkage

    if len(points) < 2:
        return [np.zeros(len(points), dtype=np.int64) for _ in [*cuts, *counts]]
    sample, nearest = covering_sample(points, cover, seed)
    tree = linkage(points[sample], method="average", metric=metric)
    rules = [(cut, "distance") for cut in cuts] + [(count, "maxclust") for count in counts]
    return [_renumbered(fcluster(tree, value, criterion=criterion)[nearest]) for value, criterion in rules]


def _renumbered(labels: np.ndarray) -> np.ndarray:
    """Cluster ids 0 .. K-1 in order of first appearance."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(np.argsort(first))
    return order[inverse].astype(np.int64)


def _spread(levels: list[np.ndarray], counted: np.ndarray, cuts: list[float | None]) -> SegmentLevels:
    segments = []
    for labels in levels:
        full = np.full(len(counted), -1, dtype=np.int64)
        full[counted] = labels
        segments.append(full)
    return SegmentLevels(segments, counted, cuts)


def segment_by_features(features: torch.Tensor, opacity: torch.Tensor, cuts: list[float] | None, opaque: float,
                        seed: int = SEED, counts: list[int] | None = None) -> SegmentLevels:
    """The feature tree (module docstring) of Gaussians with `features` (N, D) and `opacity` (N,): its one
    dendrogram cut at the heights `cuts` (one level each), then into each of `counts` segments (one level
    each, after those of the cuts)."""
    cuts, counts = list(cuts or []), list(counts or [])
    if not cuts and not counts:
        raise ValueError("give cuts, counts or both")
    values = features.detach().float().cpu().numpy()  # float32: 128 bytes a Gaussian at D = 32
    norms = np.linalg.norm(values, axis=1)
    counted = seen(features.detach().cpu()).numpy() & (opacity.detach().cpu().numpy() > opaque)
    if not counted.any():
        raise InputError("segment: no Gaussian has a feature and an opacity above "
                         f"{opaque} (was the field lifted? `openhype train` lifts it)")
    directions = values[counted] / norms[counted, None]
    # every direction within the finest cut of a sampled one: |a - b|^2 = 2 (1 - cos) for unit vectors
    cover = float(np.sqrt(2.0 * min(cuts))) if cuts else None
    levels = _dendrogram_levels(directions, "cosine", cuts, counts, seed, cover)
    return _spread(levels, counted, [*cuts, *[None] * len(counts)])


def _kmeans(points: np.ndarray, count: int, seed: int) -> np.ndarray:
    """(M,) cluster ids of `points` (M, F) in at most `count` clusters: scikit-learn's k-means (greedy
    k-means++ starts, the best of `RESTARTS` runs by within-cluster sum of squares) fitted on a seeded sample
    of at most `KMEANS_SAMPLE` points; every point then joins its nearest centre."""
    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning

    rng = np.random.default_rng(seed)
    fitted = points if len(points) <= KMEANS_SAMPLE else points[rng.choice(len(points), KMEANS_SAMPLE, replace=False)]
    count = min(count, len(np.unique(fitted, axis=0)))  # coinciding points: fewer clusters
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # fewer distinct clusters than asked: what it says
        model = KMeans(n_clusters=count, n_init=RESTARTS, random_state=seed).fit(fitted)
    return model.predict(points)


def _whitened(directions: np.ndarray, dims: int) -> np.ndarray:
    """(M, F) unit directions -> (M, min(dims, F)): projected onto their leading principal directions, each
    scaled to unit standard deviation (directions of no spread stay 0)."""
    centred = directions - directions.mean(0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    projected = centred @ axes[:dims].T
    spread = projected.std(0)
    return projected / np.where(spread > 1e-12, spread, 1.0)


def split_segments(features: torch.Tensor, segments: np.ndarray, parts: int, seed: int = SEED) -> np.ndarray:
    """Level 1 (module docstring): every segment of `segments` (N,) (-1: none) split by k-means into `parts`
    clusters of its Gaussians' `features` (N, D), whitened over `PART_DIMS` principal directions; (N,) ids
    0 .. K-1 in order of each part's first Gaussian, -1 where `segments` is."""
    directions = _unit_rows(features.detach().float().cpu().numpy())
    split = np.full(len(segments), -1, dtype=np.int64)
    offset = 0
    for segment in np.unique(segments[segments >= 0]):
        members = np.flatnonzero(segments == segment)
        labels = np.zeros(len(members), dtype=np.int64)
        if len(members) > parts:
            labels = _kmeans(_whitened(directions[members].astype(np.float64), PART_DIMS), parts, seed)
        labels = _renumbered(labels)
        split[members] = labels + offset
        offset += int(labels.max()) + 1
    counted = split >= 0
    split[counted] = _renumbered(split[counted])
    return split


def segment_tree(features: torch.Tensor, opacity: torch.Tensor, object_cut: float, parts: int, opaque: float,
                 seed: int = SEED) -> SegmentLevels:
    """The two-level tree of the module docstring: the dendrogram cut at `object_cut` (level 0), each of its
    segments split into `parts` (level 1)."""
    objects = segment_by_features(features, opacity, [object_cut], opaque, seed)
    parts_level = split_segments(features, objects.segments[0], parts, seed)
    return SegmentLevels([objects.segments[0], parts_level], objects.counted, [object_cut, None])


def segment_by_geometry(means: np.ndarray, colours: np.ndarray, counted: np.ndarray, counts: list[int],
                        seed: int = SEED) -> SegmentLevels:
    """The geometry-only baseline: positions (N, 3) and colours (N, 3), each standardised, of the `counted`
    Gaussians clustered into `counts` segments per level."""
    points = np.concatenate([means, colours], axis=1)[counted].astype(np.float64)
    points = (points - points.mean(0)) / np.maximum(points.std(0), 1e-12)
    return _spread(_dendrogram_levels(points, "euclidean", [], counts, seed), counted, [None] * len(counts))


def tree_nodes(levels: SegmentLevels) -> list[dict[str, Any]]:
    """tree.json's nodes: level-0 segments first, then level 1, ...; each with its parent (the segment of
    the level above that holds it) and its Gaussians (indices in the field's, and the export's, order)."""
    nodes: list[dict[str, Any]] = []
    ids: list[dict[int, int]] = []
    for level, segments in enumerate(levels.segments):
        ids.append({})
        for segment in range(levels.counts[level]):
            members = np.flatnonzero(segments == segment)
            parent = None
            if level > 0:
                above = levels.segments[level - 1][members[0]]
                parent = ids[level - 1][int(above)]
            ids[level][segment] = len(nodes)
            nodes.append({"id": len(nodes), "parent": parent, "level": level, "segment": segment,
                          "gaussians": members.tolist()})
    return nodes


def level_span(level: int, levels: int, steps: int) -> tuple[int, int]:
    """(first, last) geodesic steps (1 = finest .. `steps`) whose relevancy names the nodes of `level`
    (0 = coarsest) of a tree of `levels` levels: the steps split into `levels` equal spans, the coarsest
    span for level 0; at least one step each."""
    bounds = np.linspace(0, steps, levels + 1).round().astype(int)  # span k covers steps bounds[k]+1 .. bounds[k+1]
    span = levels - 1 - level  # spans count from the finest end
    last = max(int(bounds[span + 1]), 1)
    return min(int(bounds[span]) + 1, last), last


def label_nodes(nodes: list[dict[str, Any]], relevancies: dict[int, torch.Tensor], phrases: list[str],
                top: int = 3) -> None:
    """Give every node of the levels in `relevancies` its `top` phrases by the mean, over its Gaussians, of its
    level's relevancies (`relevancies[level]`: M phrases x N Gaussians)."""
    values = {level: relevancy.detach().float().cpu().numpy() for level, relevancy in relevancies.items()}
    for node in (node for node in nodes if node["level"] in values):
        mean = values[node["level"]][:, node["gaussians"]].mean(axis=1, dtype=np.float64)
        order = np.argsort(-mean)[:top]
        node["labels"] = [[phrases[int(i)], float(mean[i])] for i in order]


def naming_metric(levels: SegmentLevels, nodes: list[dict[str, Any]], truth: list[np.ndarray],
                  names: list[dict[int, str]]) -> list[float | None]:
    """Per level, the percent of ground-truth regions (ids `truth[level]` (N,), labels `names[level]`)
    whose best-matching segment's first label is their own; None where a level has no region."""
    by_segment = {(node["level"], node["segment"]): node for node in nodes}
    shares = []
    for level, (ids, labels) in enumerate(zip(truth, names)):
        best = _best_ious(levels.segments[level], ids, levels.counted)
        named = [bool(by_segment[(level, segment)]["labels"])
                 and by_segment[(level, segment)]["labels"][0][0] == labels[region]
                 for region, (segment, _) in best.items() if region in labels]
        shares.append(100 * float(np.mean(named)) if named else None)
    return shares


def _best_ious(segments: np.ndarray, truth: np.ndarray, counted: np.ndarray) -> dict[int, tuple[int, float]]:
    """Ground-truth region id -> (best segment, its IoU) over the counted Gaussians."""
    best = {}
    seg, gt = segments[counted], truth[counted]
    for region in np.unique(gt[gt > 0]):
        inside = gt == region
        candidates = np.unique(seg[inside])
        ious = [((inside & (seg == s)).sum() / (inside | (seg == s)).sum(), int(s)) for s in candidates]
        iou, segment = max(ious)
        best[int(region)] = (segment, float(iou))
    return best


def segment_metric(levels: SegmentLevels, object_ids: np.ndarray, part_ids: np.ndarray,
                   object_of_part: dict[int, int]) -> dict[str, Any]:
    """The metric of the module docstring (percent) for a two-level tree."""
    objects = _best_ious(levels.segments[0], object_ids, levels.counted)
    parts = _best_ious(levels.segments[1], part_ids, levels.counted)
    under = []
    for part, (segment, _) in parts.items():
        whole = objects.get(object_of_part[part])
        if whole is None:
            continue
        member = np.flatnonzero(levels.segments[1] == segment)[0]
        under.append(levels.segments[0][member] == whole[0])

    def summary(best: dict[int, tuple[int, float]]) -> dict[str, Any]:
        ious = np.array([iou for _, iou in best.values()])
        return {"count": len(ious), "miou": 100 * float(ious.mean()) if len(ious) else None,
                "recall_at_0.5": 100 * float((ious >= 0.5).mean()) if len(ious) else None}

    return {"objects": summary(objects), "parts": summary(parts),
            "parts_under_their_object": 100 * float(np.mean(under)) if under else None,
            "segments": levels.counts}
