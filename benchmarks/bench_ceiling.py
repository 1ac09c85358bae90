"""What a perfect field would score under the evaluation protocol: the ceiling every results table sits under.

A perfect field renders, at every test pixel, the target of the pixel's ground-truth region: each region's
train-view encoder features averaged (over every train mask of that region), encoded by the run's auto-encoder
and extrapolated, the target the consensus of features aims at. The rendered ceiling fills each test view's
ground-truth masks (the smallest covering each pixel) with their region's target and scores the maps with the
run's protocol; regions no train view shows keep the test mask's own target. The 3D ceiling gives every
labelled surface point of the 3D metric (`openhype.outputs.evaluation3d.ground_truth_points`) its part's target (its
object's where it has no part, the room's elsewhere) and scores those points as the metric scores Gaussians.
The walk ceiling is the walk fidelity (`openhype.outputs.walk_fidelity`) of the rendered ceiling's pixels.
Needs a synthetic scene with ground-truth masks (`preprocess.masks=gt`, the default).

Usage: python benchmarks/bench_ceiling.py SCENE_OR_RUN [--out RUN]
  SCENE_OR_RUN: a run directory (its preprocess and auto-encoder are used) or a synthetic scene (then preprocess
  and the auto-encoder run with the defaults into --out, default SCENE/../ceiling-run, and are reused next time).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from benchmarks.probes.ceiling import region_targets, rendered_ceiling, three_d_ceiling, walk_ceiling
from openhype.core.config import Config
from openhype.core.config_loader import config_from_dict
from openhype.core.data import load_scene
from openhype.core.errors import run_script
from openhype.core.run_store import RunStore
from openhype.outputs.walk_fidelity import walks_line
from openhype.studies.compare import prepare_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("source", metavar="SCENE_OR_RUN")
    parser.add_argument("--out", default=None, help="where a scene's run is prepared (default SCENE/../ceiling-run)")
    args = parser.parse_args()
    source = Path(args.source)
    started = time.perf_counter()
    if (source / "run.json").exists():
        store = RunStore(source).require()
        config = config_from_dict(store.saved_config())
    else:
        scene = load_scene(source)
        store, config = RunStore(Path(args.out) if args.out else source.parent / "ceiling-run"), Config()
        with store.lock("bench_ceiling"):
            prepare_run(scene, store, config)
    if store.scene().synthetic is None:
        raise SystemExit(f"{store.scene().root}: the ceiling needs a synthetic scene (its region ids)")
    targets = region_targets(store, config.train.root_target)
    rendered = rendered_ceiling(store, config, targets)
    three_d = three_d_ceiling(store, config, targets)
    walks = walk_ceiling(store, config, targets)
    summary, summary_3d = rendered["summary"], three_d["summary"]
    print(f"{store.root}: the ceiling under the protocol ({len(targets)} regions' mean-feature targets; "
          f"encoder {rendered['encoder']}; {time.perf_counter() - started:.0f} s)")
    print(f"  rendered (ground-truth test masks filled with their region's target, {summary['overall']['count']} "
          f"prompts): object mIoU {summary['object']['miou']:.1f} acc {summary['object']['acc']:.1f}, part mIoU "
          f"{summary['part']['miou']:.1f} acc {summary['part']['acc']:.1f}, overall {summary['overall']['miou']:.1f}")
    print(f"  3D (the {three_d['points']} labelled surface points, each its region's target): object mIoU "
          f"{summary_3d['object']['miou']:.1f}, part mIoU {summary_3d['part']['miou']:.1f}")
    print(f"  {walks_line(walks)}")


if __name__ == "__main__":
    run_script(main)
