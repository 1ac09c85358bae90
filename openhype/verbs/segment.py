"""Segment a trained splat's Gaussians into a labelled part -> object tree, with no prompt.

The Gaussians' own features are clustered at two levels: objects by a dendrogram cut at a height read
from the run's own train masks, then parts inside each object, as many as the masks' trees give a parent
(see `openhype.outputs.segments`). Writes
OUT/tree.json (the nodes: level, parent, Gaussians in the export's order, best phrases), OUT/segments.ply
(the export's 3DGS PLY with int properties segment_0 and segment_1) and OUT/segments.png (a test view and
its segments at both levels, and the tree). Phrases are the scene's labels (synthetic scenes) and --phrases;
on synthetic scenes tree.json also holds the metric against the ground-truth objects and parts, and the
same metric for a geometry-only baseline (positions and colours clustered alike).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.verbs.common import field_help

    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("--field", help=field_help("field whose Gaussians to segment"))
    parser.add_argument("--phrases", default="", help="phrases to name the segments with, comma-separated "
                        "(after the scene's own labels)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default RUN/segments)")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.core.atomic import check_writable
    from openhype.verbs.common import chosen_kind, open_run

    store, config = open_run(args)
    with store.lock("segment", shared=True):  # train's clean-up keeps away from what it writes
        kind = chosen_kind(args, config)
        out = Path(args.out) if args.out else store.segments_dir
        check_writable(out)
        from openhype.outputs.segment_run import segment_run
        from openhype.outputs.walks import split_phrases

        tree = segment_run(store, config, kind, split_phrases(args.phrases), out)
        print(f"segment: {tree['counted']} of {tree['gaussians']} Gaussians in {tree['segments'][0]} level-0 and "
              f"{tree['segments'][1]} level-1 segments (cut {tree['cuts']['level_0']:.3f}, "
              f"{tree['parts']['per_segment']} parts per segment) in {tree['seconds']:.1f} s; "
              f"wrote {out / 'tree.json'}, "
              f"{out / 'segments.ply'} and {out / 'segments.png'}")
        for name, key in (("segments", "metric"), ("geometry-only baseline", "geometry_baseline")):
            if key in tree:
                metric = tree[key]
                print(f"segment: {name}: objects recall@0.5 {metric['objects']['recall_at_0.5']:.1f}% (mIoU "
                      f"{metric['objects']['miou']:.1f}, {metric['objects']['count']}), parts recall@0.5 "
                      f"{metric['parts']['recall_at_0.5']:.1f}% (mIoU {metric['parts']['miou']:.1f}, "
                      f"{metric['parts']['count']}), parts under their object's segment "
                      f"{metric['parts_under_their_object']:.1f}%")
        named = tree.get("metric", {}).get("named")
        if named and None not in named.values():
            print(f"segment: named by their own label (the matched segments' first phrase): objects "
                  f"{named['objects']:.1f}%, parts {named['parts']:.1f}%")
