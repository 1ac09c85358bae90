"""Query time per view: one render, the exact path and the fast path (each distinct feature decoded once),
on the same views in one run, with the per-prompt IoU difference between the paths; for a field with
Gaussians the Gaussian path too (`query.path=gaussians`: the one-off decode of the Gaussians, then per view
the scoring of its prompts on the Gaussians and the composite of their relevancies, first with every prompt
new to the view, then with prompts already scored for an earlier view, as in an evaluation); and the
discrete alternative (rendering the field once per level, T times).

Usage: .venv/bin/python benchmarks/bench_query.py RUN [--fields splat,nerf] [--views 3] [--baseline]
       [--quanta 1e-4,0.2,0.4]
RUN is a run directory with trained fields (e.g. openhype-demo/run after `openhype demo`). --baseline
also times the 2D baseline's maps (the test views' own masks: piecewise constant).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from openhype.core.config_loader import load_config
from openhype.core.errors import run_script
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation import (
    LabelledView,
    PixelRelevancy,
    baseline_2d_tangent_map,
    native_views,
    protocols_for,
    score_view,
)
from openhype.query.composited import GaussianScorer
from openhype.query.engine import QueryEngine, engine_for
from openhype.query.gaussians import decode_gaussians
from openhype.stages.lifting import gaussian_features
from representations.base import has_gaussians


def timed_path(engine: QueryEngine, tangent_map: torch.Tensor, view: LabelledView, protocols) -> tuple[float, float,
                                                                                                      list, int]:
    """(traversal + decoding s, scoring s, scored prompts, representatives) of one path on one view."""
    started = time.perf_counter()
    decoded = engine.decode_view(tangent_map)
    decode_s = time.perf_counter() - started
    started = time.perf_counter()
    scored = score_view(view, PixelRelevancy(engine, decoded), protocols)[engine.config.aggregation]
    return decode_s, time.perf_counter() - started, scored, decoded.representatives


def gaussian_path(name: str, store: RunStore, field, maps: list, exact: QueryEngine,
                  references: list[list[dict]]) -> None:
    """Print the Gaussian path against the exact one (its scored prompts of each view: `references`)."""
    protocols = protocols_for(exact, maps[0][0].size[1], (exact.config.aggregation,))
    features = gaussian_features(field, exact.config.gaussian_features, str(store.field_dir(name)))
    gaussians = decode_gaussians(exact, features)  # the one-off decode (what the run's cache saves again)
    render = 1000 * float(np.mean([render_s for _, _, render_s in maps]))
    single_ms, fresh_ms, kept_ms, gaps, per_prompt = [], [], [], [], {}
    kept = GaussianScorer(exact, field, gaussians)
    for (view, _, _), reference in zip(maps, references):
        single = GaussianScorer(exact, field, gaussians).view(view.frame.camera)  # one new prompt on its own
        single.relevancy(view.prompts[0].prompt)
        single_ms.append(1000 * single.seconds)
        fresh = GaussianScorer(exact, field, gaussians).view(view.frame.camera)  # every prompt new
        scored = score_view(view, fresh, protocols)[exact.config.aggregation]
        fresh_ms.append(1000 * fresh.seconds)
        again = kept.view(view.frame.camera)  # prompts scored for earlier views are kept
        score_view(view, again, protocols)
        kept_ms.append(1000 * again.seconds)
        for a, b in zip(reference, scored):
            gaps.append(b["iou"] - a["iou"])
            per_prompt.setdefault(a["prompt"], []).append(b["iou"] - a["iou"])
    print(f"  {name} gaussian path ({len(features)} Gaussians, {exact.config.gaussian_features} features): one-off "
          f"decode {gaussians.seconds:.1f} s; per view with its {np.mean([len(v.prompts) for v, _, _ in maps]):.0f} "
          f"prompts new: {np.mean(fresh_ms):.0f} ms ({np.mean(fresh_ms) / render:.2f}x one render of {render:.0f} ms); "
          f"with prompts kept from earlier views: {np.mean(kept_ms):.0f} ms ({np.mean(kept_ms) / render:.2f}x); "
          f"one new prompt: {np.mean(single_ms):.0f} ms ({np.mean(single_ms) / render:.2f}x)")
    print(f"    IoU of the gaussian path minus the exact path: mean {np.mean(gaps):+.2f}, max |.| "
          f"{np.max(np.abs(gaps)):.2f} points over {len(gaps)} prompts")
    for prompt, values in sorted(per_prompt.items(), key=lambda item: np.mean(item[1])):
        print(f"      {prompt:32s} {np.mean(values):+6.2f} ({len(values)} views)")


def compare_paths(name: str, maps: list[tuple[LabelledView, torch.Tensor, float | None]], fast_paths: list[QueryEngine],
                  exact: QueryEngine, discrete_s: list[float] | None = None) -> list[list[dict]]:
    """Print the exact path and each fast path (one per quantum) on the same maps; returns the exact path's
    scored prompts of each view."""
    protocols = protocols_for(exact, maps[0][0].size[1], (exact.config.aggregation,))
    paths = {"exact": exact, **{f"fast q={engine.config.quantum:g}": engine for engine in fast_paths}}
    rows = {label: [] for label in paths}
    differences = {label: [] for label in paths}
    flips = dict.fromkeys(paths, 0)
    representatives = {label: [] for label in paths}
    pixels, references = [], []
    for view, tangent_map, render_s in maps:
        pixels.append(tangent_map.shape[0] * tangent_map.shape[1])
        for label, engine in paths.items():
            decode_s, score_s, scored, count = timed_path(engine, tangent_map, view, protocols)
            rows[label].append((render_s, decode_s, score_s))
            representatives[label].append(count)
            if label == "exact":
                reference = scored
                references.append(scored)
            else:
                differences[label] += [abs(a["iou"] - b["iou"]) for a, b in zip(reference, scored)]
                flips[label] += sum(a["hit"] != b["hit"] for a, b in zip(reference, scored))
    render = None if maps[0][2] is None else 1000 * float(np.mean([r[0] for r in rows["exact"]]))
    for label in paths:
        decode = 1000 * float(np.mean([r[1] for r in rows[label]]))
        score = 1000 * float(np.mean([r[2] for r in rows[label]]))
        if render is None:
            print(f"  {name} {label}: traversal and decoding {decode:.0f} ms/view (no render); scoring every "
                  f"prompt {score:.0f} ms")
        else:
            query = render + decode
            print(f"  {name} {label}: {query:7.0f} ms/view = render {render:.0f} + traversal and decoding "
                  f"{decode:.0f} ({query / render:.2f}x one render); scoring every prompt {score:.0f} ms")
        if label != "exact":
            gaps = differences[label]
            print(f"    {np.mean(representatives[label]):.0f} of {np.mean(pixels):.0f} pixels decoded; per-prompt "
                  f"|IoU difference| to exact: max {max(gaps):.2f}, mean {np.mean(gaps):.3f} points over "
                  f"{len(gaps)} prompts ({sum(d > 0.5 for d in gaps)} above 0.5); localisation hits changed: "
                  f"{flips[label]}")
    if discrete_s:
        discrete = 1000 * float(np.mean(discrete_s))
        decode = 1000 * float(np.mean([r[1] for r in rows["exact"]]))
        print(f"  {name} rendering {exact.config.steps} levels instead (a discrete hierarchy): {discrete + decode:.0f} "
              f"ms/view ({(discrete + decode) / (render + decode):.2f}x the exact continuous traversal)")
    return references


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", metavar="RUN")
    parser.add_argument("--fields", default="splat,nerf")
    parser.add_argument("--views", type=int, default=3)
    parser.add_argument("--baseline", action="store_true", help="also the 2D baseline's maps")
    parser.add_argument("--discrete", action="store_true", help="also time rendering T levels")
    parser.add_argument("--quanta", default=None,
                        help="comma-separated grid sides of the fast path (default: the run's query.quantum); "
                             "coarser grids share more decodes and move each feature further")
    args = parser.parse_args()
    store = RunStore(Path(args.run_dir)).require()
    config = load_config(store.config_file)
    quanta = [config.query.quantum] if args.quanta is None else [float(q) for q in args.quanta.split(",")]
    exact = engine_for(store, dataclasses.replace(config.query, exact=True))
    fast_paths = [QueryEngine(exact.autoencoder, exact.encode_text, dataclasses.replace(config.query, exact=False,
                                                                                       quantum=q), exact.device)
                  for q in quanta]
    views = native_views(store.scene())[:args.views]
    print(f"query benchmark on {store.root}: {len(views)} test views at {views[0].size[1]}x{views[0].size[0]}, "
          f"T = {config.query.steps} geodesic steps, torch threads "
          f"{torch.get_num_threads()}")
    for kind in [k.strip() for k in args.fields.split(",")]:
        if store.field_stamp(kind) is None:
            print(f"  {kind}: not trained in this run (openhype train {store.root} --field {kind})")
            continue
        field = store.load_field(kind, exact.device)
        maps, discrete_s = [], []
        with torch.no_grad():
            for view in views:
                started = time.perf_counter()
                feature = field.render(view.frame.camera).feature
                maps.append((view, feature, time.perf_counter() - started))
                if args.discrete:
                    started = time.perf_counter()
                    for _ in range(config.query.steps):  # one render per level of a discrete hierarchy
                        field.render(view.frame.camera)
                    discrete_s.append(time.perf_counter() - started)
        references = compare_paths(kind, maps, fast_paths, exact, discrete_s)
        if has_gaussians(field):
            gaussian_path(kind, store, field, maps, exact, references)
    if args.baseline:
        records = {r.name: r for r in store.mask_data(splits=("test",)).test}
        maps = [(view, baseline_2d_tangent_map(store, records[view.frame.name]), None) for view in views]
        compare_paths("2D baseline", maps, fast_paths, exact)


if __name__ == "__main__":
    run_script(main)
