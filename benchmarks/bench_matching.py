"""How well the train masks are matched across views (`train.consensus = matched`), on a synthetic run.

Renders every train view's depth with a trained field of RUN (as training does after `train.consensus_at`
of the steps: half resolution, pixels above the opacity cut), matches the masks (`openhype.stages.mask_matching`)
and prints, against the scene's region ids (a synthetic part / object / group / room): the share of
matches that join masks of one region (precision), the share of same-region mask pairs of different views
that are matched (recall, an upper bound: two views need not both see a region), matches per mask, the
time, and how far the targets lie from their region's mean direction before and after the consensus of
targets, and from the target of the region's mean encoder feature before and after the consensus of features.
Precision, recall and unmatched masks are also given per level (part, object), and `--scale` matches at
another share of the resolution than training's default (`train.consensus_match_scale`). `--neighbours K`
matches each view against its K nearest views (0: every pair; default training's
`train.consensus_neighbours`); `--views N` matches the first N train views only (how the time grows with
the views); the pairs compared and the seconds of choosing them are printed. `--sets tracks` (training's
default, `train.consensus_sets`) averages each mask over its track, and the tracks' pairs of masks that
join one region are printed too; `--sets matches` over its direct matches.

Usage: python -m benchmarks.bench_matching RUN [--field splat] [--overlap 0.5] [--tolerance 0.05] [--scale 0.5]
       [--neighbours 8] [--views N] [--sets tracks|matches]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from benchmarks.probes.consensus import angle_between
from benchmarks.probes.tracks import track_edges
from openhype.core.config import TrainConfig
from openhype.core.errors import InputError, run_script
from openhype.core.latents import encode_masks
from openhype.core.run_store import RunStore
from openhype.stages.mask_matching import (
    consensus_targets,
    nearest_pairs,
    scored_matches,
    track_targets,
    tracks,
)
from openhype.stages.supervision import match_geometry


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", metavar="RUN")
    parser.add_argument("--field", default="splat", help="the trained field whose depth matches (default splat)")
    parser.add_argument("--overlap", type=float, default=TrainConfig.consensus_overlap)
    parser.add_argument("--tolerance", type=float, default=TrainConfig.consensus_depth_tolerance)
    parser.add_argument("--scale", type=float, default=TrainConfig.consensus_match_scale,
                        help="share of the resolution matched at")
    parser.add_argument("--neighbours", type=int, default=TrainConfig.consensus_neighbours,
                        help="views each view is matched against (0: every other view)")
    parser.add_argument("--views", type=int, default=None, help="match the first N train views only")
    parser.add_argument("--sets", choices=("tracks", "matches"), default=TrainConfig.consensus_sets,
                        help="what each mask is averaged with")
    args = parser.parse_args()
    store = RunStore(Path(args.run_dir)).require()
    mask_data, latents, scene = store.mask_data(splits=("train",)), store.latents(), store.scene()
    if args.views is not None:
        rows = latents.rows(args.views - 1).stop if 0 < args.views <= len(mask_data.train) else None
        if rows is None:
            raise InputError(f"--views: between 1 and {len(mask_data.train)}, got {args.views}")
        mask_data = dataclasses.replace(mask_data, train=mask_data.train[:args.views])
        latents = dataclasses.replace(latents, targets=latents.targets[:rows], tangents=latents.tangents[:rows],
                                      latents=latents.latents[:rows],
                                      image_names=latents.image_names[:args.views],
                                      offsets=latents.offsets[:args.views + 1])
    field = store.load_field(args.field)
    cameras = [scene.frame(record.name).camera for record in mask_data.train]
    targets = torch.from_numpy(latents.targets).double()
    started = time.perf_counter()
    views = match_geometry(field, cameras, mask_data, args.scale)
    rendered = time.perf_counter() - started
    choosing = time.perf_counter()
    count = len(views)
    compared = len(nearest_pairs(views, args.neighbours, args.tolerance)) if 0 < args.neighbours < count - 1 \
        else count * (count - 1) // 2
    choosing = time.perf_counter() - choosing
    edges, scores = scored_matches(views, args.overlap, args.tolerance, args.neighbours)
    seconds = time.perf_counter() - started - choosing  # the choice of pairs is counted once, inside scored_matches
    labels = tracks(edges, scores, np.repeat(np.arange(len(views)), [view.count for view in views]))

    def merged_of(values: torch.Tensor) -> torch.Tensor:  # what the consensus averages over: tracks or matches
        return track_targets(values, labels) if args.sets == "tracks" else consensus_targets(values, edges)

    merged = merged_of(targets)
    regions = [(level, int(region)) for record in mask_data.train
               for level, region in zip(record.levels, record.region_ids)]
    same = np.array([regions[a] == regions[b] and regions[a][0] != "unknown" for a, b in edges], dtype=bool)
    counts = Counter(key for key in regions if key[0] != "unknown")
    pairs = sum(n * (n - 1) // 2 for n in counts.values())
    per_mask = np.bincount(edges.reshape(-1), minlength=len(regions))
    print(f"{store.root}, field {args.field}: {len(mask_data.train)} train views, {len(regions)} masks, "
          f"{len(edges)} matches in {seconds:.1f} s ({rendered:.1f} s rendering depth; overlap {args.overlap}, "
          f"depth tolerance {args.tolerance}, scale {args.scale})")
    how = f"each view with its {args.neighbours} nearest" if 0 < args.neighbours < count - 1 else "every pair"
    print(f"  views compared: {compared} pairs ({how}; choosing them {choosing:.1f} s)")
    print(f"  precision {same.mean() if len(same) else float('nan'):.3f} (matches within one region), "
          f"recall {same.sum() / max(pairs, 1):.3f} (of the {pairs} same-region pairs)")
    print(f"  matches per mask: median {np.median(per_mask):.0f}, unmatched masks {np.mean(per_mask == 0):.1%}")
    chained = track_edges(labels)
    joined = np.array([regions[a] == regions[b] and regions[a][0] != "unknown" for a, b in chained], dtype=bool)
    sizes = np.bincount(labels)
    long = sizes[sizes > 1]
    print(f"  tracks: {len(long)} of two masks or more (median {np.median(long) if len(long) else 0:.0f} masks), "
          f"precision {joined.mean() if len(joined) else float('nan'):.3f}, recall {joined.sum() / max(pairs, 1):.3f} "
          f"(their pairs of masks; the consensus averages over {args.sets})")
    levels = np.array([level for level, _ in regions])
    for level in ("part", "object"):
        mine = levels[edges[:, 0]] == level if len(edges) else np.zeros(0, dtype=bool)
        level_pairs = sum(n * (n - 1) // 2 for key, n in counts.items() if key[0] == level)
        print(f"  {level}s: precision {same[mine].mean() if mine.any() else float('nan'):.3f}, recall "
              f"{same[mine].sum() / max(level_pairs, 1):.3f}, unmatched {np.mean(per_mask[levels == level] == 0):.1%} "
              f"of {int((levels == level).sum())} masks")
    groups: dict = {}
    for row, key in enumerate(regions):
        groups.setdefault(key, []).append(row)
    mean_of = torch.zeros_like(targets)
    for rows in groups.values():
        mean_of[rows] = torch.nn.functional.normalize(targets[rows], dim=-1).mean(0)
    known = torch.tensor([key[0] != "unknown" for key in regions])
    before = angle_between(targets[known], mean_of[known]).median()
    after = angle_between(merged[known], mean_of[known]).median()
    print(f"  targets to their region's mean direction: median {before:.3f} rad per view, {after:.3f} after the "
          f"consensus of targets (train.consensus_space=targets)")
    # the default consensus averages the masks' encoder features and encodes the mean again: its yardstick is
    # the target of the region's mean feature
    features = torch.from_numpy(mask_data.train_features()).double()
    mean_feature = torch.zeros_like(features)
    for rows in groups.values():
        mean_feature[rows] = torch.nn.functional.normalize(features[rows].mean(0), dim=0)
    model = store.autoencoder()
    region_targets = encode_masks(model, mean_feature.float())[2].double()
    merged_features = encode_masks(model, merged_of(features).float())[2].double()
    print(f"  targets to their region's mean feature's target: median "
          f"{angle_between(targets[known], region_targets[known]).median():.3f} rad per view, "
          f"{angle_between(merged_features[known], region_targets[known]).median():.3f} after the consensus of "
          f"features (the default)")


if __name__ == "__main__":
    run_script(main)
