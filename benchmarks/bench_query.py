"""Query time per view, split into render, traversal and decoding, against the discrete alternative.

Usage: .venv/bin/python benchmarks/bench_query.py RUN [--fields splat,nerf] [--views 3]
RUN is a run directory with trained fields (e.g. openhype-demo/run after `openhype demo`, or
`openhype train RUN --field nerf` on it). The continuous traversal renders the feature field once and
samples T points on each pixel's geodesic; a discrete hierarchy (LERF/LangSplat style) renders the field
once per level, T times. Both decode T features per pixel, so the ratio compares
T renders + decoding with one render + traversal + decoding, each render measured here.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from openhype.config import load_config  # noqa: E402
from openhype.query import engine_for  # noqa: E402
from openhype.run_store import RunStore  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", metavar="RUN")
    parser.add_argument("--fields", default="splat,nerf")
    parser.add_argument("--views", type=int, default=3)
    args = parser.parse_args()
    store = RunStore(Path(args.run_dir)).require()
    engine = engine_for(store, load_config(store.config_file).query)
    steps = engine.config.steps
    frames = store.scene().split("test")[:args.views]
    print(f"query benchmark on {store.root}: {len(frames)} test views at {frames[0].camera.width}x"
          f"{frames[0].camera.height}, T = {steps} geodesic steps, torch threads {torch.get_num_threads()}")
    for kind in [k.strip() for k in args.fields.split(",")]:
        if store.field_stamp(kind) is None:
            print(f"  {kind}: not trained in this run (openhype train {store.root} --field {kind})")
            continue
        field = store.load_field(kind, engine.device)
        render_s, traversal_s, decoding_s, discrete_render_s = [], [], [], []
        with torch.no_grad():
            for frame in frames:
                started = time.perf_counter()
                feature = field.render(frame.camera).feature
                render_s.append(time.perf_counter() - started)
                decoded = engine.decode_view(feature)
                traversal_s.append(decoded.timings["traversal_s"])
                decoding_s.append(decoded.timings["decoding_s"])
                del decoded
                started = time.perf_counter()
                for _ in range(steps):  # one render per level of a discrete hierarchy
                    field.render(frame.camera)
                discrete_render_s.append(time.perf_counter() - started)
        render, traversal, decoding = (1000 * float(np.mean(v)) for v in (render_s, traversal_s, decoding_s))
        discrete = 1000 * float(np.mean(discrete_render_s)) + decoding
        ours = render + traversal + decoding
        print(f"  {kind}: {ours:.0f} ms/view = render {render:.0f} + traversal {traversal:.0f} + decoding "
              f"{decoding:.0f}; rendering {steps} levels instead: {discrete:.0f} ms/view "
              f"({discrete / ours:.2f}x the continuous traversal)")


if __name__ == "__main__":
    main()
