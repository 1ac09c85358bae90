"""How the 3D metric moves when the least visible Gaussians count as unseen.

For each run (a synthetic scene's run with a lifted splat), every Gaussian's visibility is its largest
compositing weight alpha * T over the train views (recorded by the lift, `openhype.stages.lifting.visibility`).
Per threshold v, the Gaussians below v are treated as unseen and left out of the count (as the 3D metric's
`opaque` count leaves out the transparent ones) and object / part mIoU are scored over the rest with the run's
query settings, beside the rendered part mIoU of RUN/eval/splat/results.json: the ratio 3D / rendered.
ReLaGS reports +6.2 mIoU from pruning Gaussians by their largest blending weight.

Usage: python benchmarks/bench_visibility.py RUN [RUN ...] [--thresholds 0,0.0039,0.01,0.05,0.1,0.2,0.3]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from openhype.core.errors import InputError, run_script

THRESHOLDS = (0.0, 1 / 255, 0.01, 0.05, 0.1, 0.2, 0.3)


def measure(run: Path, thresholds: list[float]) -> list[dict]:
    """Per threshold: Gaussians counted, 3D object / part mIoU over them, and the rendered mIoU."""
    import torch

    from openhype.core.config_loader import load_config
    from openhype.core.run_store import RunStore
    from openhype.outputs import evaluation3d as metric
    from openhype.query.engine import engine_for
    from openhype.query.gaussians import cached_decoded_gaussians, gaussian_relevancies
    from openhype.stages.lifting import gaussian_features, lifted_visibility

    store = RunStore(run).require()
    results_file = run / "eval" / "splat" / "results.json"
    if not results_file.exists():
        raise InputError(f"{results_file}: missing; run `openhype eval {run} --field splat` first")
    rendered = json.loads(results_file.read_text())["summary"]
    config = load_config(store.config_file)
    engine = engine_for(store, config.query)
    field = store.load_field("splat", engine.device)
    scene = store.scene()
    features = gaussian_features(field, config.query.gaussian_features, str(store.field_dir("splat")))
    largest = lifted_visibility(field, [frame.camera for frame in scene.split("train")]).cpu().numpy()
    object_ids, part_ids, _ = metric.gaussian_truth(scene, field.to_gaussians(features))
    prompts = metric.scene_prompts(scene)
    gaussians = cached_decoded_gaussians(store, "splat", field, engine, write=False)
    relevancies = gaussian_relevancies(engine, gaussians, [label for label, _, _ in prompts]).cpu()
    rows = []
    for threshold in thresholds:
        kept = largest >= threshold
        scored = metric.score_gaussians(relevancies[:, torch.from_numpy(kept)], prompts, object_ids[kept],
                                        part_ids[kept], config.query.threshold)["summary"]
        rows.append({"threshold": threshold, "gaussians": int(kept.sum()), "object": scored["object"]["miou"],
                     "part": scored["part"]["miou"], "rendered object": rendered["object"]["miou"],
                     "rendered part": rendered["part"]["miou"]})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", metavar="RUN")
    parser.add_argument("--thresholds", default=",".join(f"{t:.4g}" for t in THRESHOLDS))
    args = parser.parse_args()
    try:
        thresholds = [float(t) for t in args.thresholds.split(",")]
    except ValueError:
        raise InputError(f"--thresholds: not a comma-separated list of numbers: {args.thresholds!r}") from None
    table = {run: measure(Path(run), thresholds) for run in args.runs}
    print(f"{'visibility >=':>13s} {'Gaussians':>10s} {'3D object':>10s} {'3D part':>8s} {'3D / rendered object':>21s} "
          f"{'3D / rendered part':>19s}   (mean over {len(table)} runs)")
    for index, threshold in enumerate(thresholds):
        rows = [rows[index] for rows in table.values()]
        mean = {key: float(np.mean([row[key] for row in rows])) for key in ("gaussians", "object", "part")}
        print(f"{threshold:13.4f} {mean['gaussians']:10.0f} {mean['object']:10.2f} {mean['part']:8.2f} "
              f"{np.mean([r['object'] / r['rendered object'] for r in rows]):21.3f} "
              f"{np.mean([r['part'] / r['rendered part'] for r in rows]):19.3f}")


if __name__ == "__main__":
    run_script(main)
