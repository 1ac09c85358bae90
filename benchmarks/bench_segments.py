"""`openhype segment`'s tree against its dendrogram cut otherwise: the earlier part cut and every segment count.

On a trained splat of a synthetic scene, the counted Gaussians' feature directions (as `openhype segment`
takes them) are clustered by the segment verb's one dendrogram. Scored against the ground-truth objects
and parts (`segments.segment_metric`, the 3D metric's membership): the verb's tree (level 0 cut at the
sibling distance read from the train masks, each segment split into parts by k-means); the dendrogram cut
at the sibling and at the child-parent distance (the part level before the k-means split); and the
dendrogram cut into each of `--counts` segments, one level scored as both. A count that recalls few parts
shows the dendrogram does not separate them there, whatever rule picks the cut.

Usage: python benchmarks/bench_segments.py RUN [--field splat] [--counts 8,16,24,32,48,64]
"""

from __future__ import annotations

import argparse

import torch

from openhype.core.config_loader import config_from_dict
from openhype.core.errors import InputError, run_script
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation3d import OPAQUE, gaussian_truth
from openhype.outputs.segment_run import run_levels
from openhype.outputs.segments import SegmentLevels, segment_by_features, segment_metric, split_segments
from openhype.stages.lifting import gaussian_features


def counts_of(text: str) -> list[int]:
    try:
        counts = [int(value) for value in text.split(",") if value.strip()]
    except ValueError:
        raise InputError(f"--counts {text!r}: expected whole numbers, e.g. 8,16,32") from None
    if not counts or min(counts) < 1:
        raise InputError(f"--counts {text!r}: expected segment counts >= 1")
    return counts


def line(name: str, metric: dict) -> str:
    objects, parts = metric["objects"], metric["parts"]
    return (f"{name:36s} objects recall@0.5 {objects['recall_at_0.5']:5.1f}% (mIoU {objects['miou']:4.1f})   "
            f"parts recall@0.5 {parts['recall_at_0.5']:5.1f}% (mIoU {parts['miou']:4.1f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", metavar="RUN")
    parser.add_argument("--field", default="splat")
    parser.add_argument("--counts", default="8,16,24,32,48,64", help="segment counts to cut into")
    args = parser.parse_args()
    counts = counts_of(args.counts)
    store = RunStore(args.run).require()
    config = config_from_dict(store.saved_config())
    scene = store.scene()
    if scene.synthetic is None:
        raise InputError(f"{scene.root}: needs a synthetic scene (its objects and parts)")
    field = store.load_field(args.field)
    features = gaussian_features(field, config.query.gaussian_features, str(store.field_dir(args.field)))
    gaussians = field.to_gaussians(features)
    opacity = torch.sigmoid(gaussians.opacity_logits)
    object_ids, part_ids, object_of_part = gaussian_truth(scene, gaussians)
    cuts, parts = run_levels(store)
    cut = segment_by_features(features, opacity, cuts, OPAQUE, counts=counts)  # one dendrogram for every row
    verb = SegmentLevels([cut.segments[0], split_segments(features, cut.segments[0], parts)], cut.counted,
                         [cuts[0], None])
    print(f"{store.root}, field {args.field}: {int(verb.counted.sum())} counted Gaussians; "
          f"{len(object_of_part)} parts")
    rows = [(f"the verb's tree ({verb.counts[0]} / {verb.counts[1]})", verb),
            (f"part cut of the dendrogram ({cut.counts[0]} / {cut.counts[1]})",
             SegmentLevels(cut.segments[:2], cut.counted, cut.cuts[:2]))]
    rows += [(f"{count} segments", SegmentLevels([segments, segments], cut.counted, [None, None]))
             for count, segments in zip(counts, cut.segments[2:])]
    for name, levels in rows:
        print(line(name, segment_metric(levels, object_ids, part_ids, object_of_part)))


if __name__ == "__main__":
    run_script(main)
