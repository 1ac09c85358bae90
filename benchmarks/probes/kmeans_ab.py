"""The verb's level 1 (each segment split into parts by k-means) with this project's k-means and with
scikit-learn's `KMeans` (greedy k-means++, `n_init` = RESTARTS, on the same seeded sample), over k-means
seeds 0-2, scored by `segments.segment_metric` on each run. Decides whether scikit-learn's serves.

Usage: python -m benchmarks.probes.kmeans_ab RUN [RUN ...]
"""

from __future__ import annotations

import sys
import time
import warnings

import numpy as np
import torch

from openhype.core.config_loader import config_from_dict
from openhype.core.run_store import RunStore
from openhype.outputs import segments
from openhype.outputs.evaluation3d import OPAQUE
from openhype.outputs.segmentation import gaussian_truth, run_levels
from openhype.stages.lifting import gaussian_features

OWN = segments._kmeans


def scikit_learn(points: np.ndarray, count: int, seed: int) -> np.ndarray:
    from sklearn.cluster import KMeans

    rng = np.random.default_rng(seed)
    sample = segments.KMEANS_SAMPLE
    fitted = points if len(points) <= sample else points[rng.choice(len(points), sample, replace=False)]
    count = min(count, len(np.unique(fitted, axis=0)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return KMeans(n_clusters=count, n_init=segments.RESTARTS, random_state=seed).fit(fitted).predict(points)


def main() -> None:
    for run in sys.argv[1:]:
        store = RunStore(run).require()
        config = config_from_dict(store.saved_config())
        field = store.load_field("splat")
        features = gaussian_features(field, config.query.gaussian_features, str(store.field_dir("splat")))
        gaussians = field.to_gaussians(features)
        object_ids, part_ids, object_of_part = gaussian_truth(store.scene(), gaussians)
        cuts, parts = run_levels(store)
        cut = segments.segment_by_features(features, torch.sigmoid(gaussians.opacity_logits), cuts, OPAQUE)
        for name, kmeans in (("own", OWN), ("scikit-learn", scikit_learn)):
            for seed in (0, 1, 2):
                segments._kmeans = lambda points, count, _seed, kmeans=kmeans, seed=seed: kmeans(points, count, seed)
                started = time.perf_counter()
                split = segments.split_segments(features, cut.segments[0], parts)
                seconds = time.perf_counter() - started
                levels = segments.SegmentLevels([cut.segments[0], split], cut.counted, [cuts[0], None])
                metric = segments.segment_metric(levels, object_ids, part_ids, object_of_part)
                print(f"{run} {name:12s} seed {seed}: parts recall@0.5 {metric['parts']['recall_at_0.5']:5.1f}% "
                      f"(mIoU {metric['parts']['miou']:5.1f}), split in {seconds:.1f} s", flush=True)
        segments._kmeans = OWN


if __name__ == "__main__":
    main()
