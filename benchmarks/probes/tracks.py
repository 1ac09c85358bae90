"""Every pair of masks that share a track (`openhype.stages.mask_matching.tracks`): the sets
`consensus_targets` averages over when given them as matches, so a track's average (`track_targets`) can be
checked against it and a track's pairs scored against the scene's regions (`benchmarks.bench_matching`).

Convention: `labels` (K,) int is each mask's track; pairs are global mask indices (i < j), int64.
"""

from __future__ import annotations

import numpy as np


def track_edges(labels: np.ndarray) -> np.ndarray:
    """(E, 2) every pair (i < j) of masks that share a track (`labels` (K,)), ordered by track. Pairs grow with
    the square of a track's length (a region seen by 200 views: 19,900)."""
    order = np.argsort(labels, kind="stable")
    starts = np.flatnonzero(np.diff(labels[order], prepend=-1))
    pairs = []
    for first, last in zip(starts, [*starts[1:], len(order)]):
        members = order[first:last]
        if len(members) > 1:
            i, j = np.triu_indices(len(members), 1)
            pairs.append(np.stack([members[i], members[j]], axis=1))
    edges = np.concatenate(pairs) if pairs else np.zeros((0, 2), dtype=np.int64)
    return np.sort(edges, axis=1).astype(np.int64)
