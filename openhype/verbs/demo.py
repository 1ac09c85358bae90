"""The whole method on the built-in synthetic scene, end to end, in about ten minutes on a laptop CPU.

synth -> preprocess (ground-truth masks, label encoder) -> train-ae -> train (splat) -> eval -> pictures,
all under OUT (default ./openhype-demo). Running it again reuses the scene, the cached preprocessing and a
finished field. The defaults are the config's (`openhype/config.py`); --set changes any of them, e.g.
--set field.kind=nerf.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", nargs="?", default="openhype-demo",
                        help="output folder (default ./openhype-demo)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> None:
    import time
    from pathlib import Path

    from openhype import atomic
    from openhype.data import load_scene
    from openhype.pipeline import Run, evaluate_run, train_run_autoencoder, train_run_field
    from openhype.preprocess import preprocess
    from openhype.run_dir import RunPaths
    from openhype.synth import generate_scene
    from openhype.verbs.common import resolve_config, write_resolved_config

    out = Path(args.out)
    scene_dir, paths = out / "scene", RunPaths(out / "run")
    config = resolve_config(args, paths)
    progress = not args.quiet
    timings = {}

    def stage(name: str, started: float) -> None:
        timings[name] = time.perf_counter() - started
        print(f"demo: {name} done in {timings[name]:.0f} s", flush=True)

    started = time.perf_counter()
    if not (scene_dir / "scene.json").exists():
        generate_scene(scene_dir, config.synth, progress=progress)
    scene = load_scene(scene_dir)
    stage("synth", started)

    started = time.perf_counter()
    preprocess(scene, paths, config.preprocess, progress=progress)
    write_resolved_config(paths, config)
    stage("preprocess", started)

    run_state = Run(paths, config)
    started = time.perf_counter()
    train_run_autoencoder(run_state, progress=progress)
    stage("train-ae", started)

    kind = config.field.kind
    started = time.perf_counter()
    train_run_field(run_state, kind, progress=progress)
    stage(f"train {kind}", started)

    started = time.perf_counter()
    results = evaluate_run(run_state, kind, progress=progress)[config.query.aggregation]
    atomic.write_json(paths.results, results)
    stage("eval", started)

    started = time.perf_counter()
    from openhype.pictures import write_run_pictures

    pictures = write_run_pictures(run_state, kind)
    stage("pictures", started)

    summary = results["summary"]
    print()
    print(f"OpenHype demo ({kind} field, {summary['overall']['count']} prompts on "
          f"{len(scene.split('test'))} test views; encoder: {results['encoder']})")
    print(f"  object prompts: mIoU {summary['object']['miou']:5.1f}  accuracy {summary['object']['acc']:5.1f}")
    print(f"  part prompts:   mIoU {summary['part']['miou']:5.1f}  accuracy {summary['part']['acc']:5.1f}")
    print(f"  test PSNR {results['psnr']:.2f} dB; query {results['timings']['query_ms_per_view']:.0f} ms/view; "
          f"total {sum(timings.values()) / 60:.1f} min")
    print(f"  results: {paths.results}")
    print(f"  pictures: {paths.pictures} ({len(pictures)} files)")
    print(f"  try: openhype query {paths.root} \"legs of the red chair\" --view 0")
