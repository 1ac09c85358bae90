"""The whole method on the built-in synthetic scene, end to end, in 3-4 minutes on 2 CPU cores.

synth -> preprocess (ground-truth masks, label encoder) -> train-ae -> train (splat) -> eval -> pictures,
all under OUT (default ./openhype-demo). Running it again reuses the scene, the cached preprocessing, the
auto-encoder and a finished field whose stamps match (--force retrains a field of other settings). The
defaults are the config's (`openhype/core/config.py`); --set changes any of them, e.g. --set field.kind=nerf.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", nargs="?", default="openhype-demo",
                        help="output folder (default ./openhype-demo)")
    parser.add_argument("--force", action="store_true", help="replace a finished field trained under other settings")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> None:
    import time
    from pathlib import Path

    from openhype.core.data import load_scene
    from openhype.core.run_store import RunStore
    from openhype.outputs.evaluation import evaluate_field
    from openhype.outputs.evaluation3d import evaluate_3d
    from openhype.outputs.pictures import write_run_pictures
    from openhype.stages.autoencoder_training import train_run_autoencoder
    from openhype.stages.preprocess import preprocess
    from openhype.stages.synth import generate_scene
    from openhype.stages.training import train_run_field
    from openhype.verbs.common import resolve_config
    from representations.registry import kind_has_gaussians

    out = Path(args.out)
    scene_dir, store = out / "scene", RunStore(out / "run")
    config = resolve_config(args, store)
    progress = not args.quiet
    timings = {}

    def stage(name: str, started: float, note: str = "") -> None:
        timings[name] = time.perf_counter() - started
        print(f"demo: {name} done in {timings[name]:.0f} s{note}", flush=True)

    with store.lock("demo"):
        started = time.perf_counter()
        if not (scene_dir / "scene.json").exists():
            generate_scene(scene_dir, config.synth, progress=progress)
        scene = load_scene(scene_dir)
        stage("synth", started)

        started = time.perf_counter()
        preprocess(scene, store, config.preprocess, progress=progress)
        store.save_config(config)
        stage("preprocess", started)

        started = time.perf_counter()
        summary = train_run_autoencoder(store, config, progress=progress)
        stage("train-ae", started, " (reused)" if summary["reused"] else "")

        kind = config.field.kind
        started = time.perf_counter()
        summary = train_run_field(store, config, kind, progress=progress, force=args.force)
        stage(f"train {kind}", started, " (reused)" if summary["reused"] else "")

        started = time.perf_counter()
        results = evaluate_field(store, config, kind, progress=progress)[config.query.aggregation]
        if kind_has_gaussians(kind):  # the 3D metric scores a field's Gaussians
            results["3d"] = evaluate_3d(store, config, kind)
        results_path = store.save_results(kind, results)
        stage("eval", started)

        started = time.perf_counter()
        pictures = write_run_pictures(store, config, kind)
        stage("pictures", started)

    summary = results["summary"]
    print()
    print(f"OpenHype demo ({kind} field, {summary['overall']['count']} prompts on "
          f"{len(scene.split('test'))} test views; encoder: {results['encoder']})")
    print(f"  object prompts: mIoU {summary['object']['miou']:5.1f}  accuracy {summary['object']['acc']:5.1f}")
    print(f"  part prompts:   mIoU {summary['part']['miou']:5.1f}  accuracy {summary['part']['acc']:5.1f}")
    if "3d" in results:
        three_d, opaque, visible = (results["3d"][key]["summary"] if key != "summary" else results["3d"]["summary"]
                                    for key in ("summary", "opaque", "visible"))
        print(f"  3D, {results['3d']['features']} features of the {results['3d']['gaussians']} Gaussians: object mIoU "
              f"{three_d['object']['miou']:5.1f}, part mIoU {three_d['part']['miou']:5.1f} (opacity > 0.1: "
              f"{opaque['object']['miou']:.1f} / {opaque['part']['miou']:.1f}; visible in a train view: "
              f"{visible['object']['miou']:.1f} / {visible['part']['miou']:.1f})")
    print(f"  test PSNR {results['psnr']:.2f} dB; query {results['timings']['query_ms_per_view']:.0f} ms/view; "
          f"total {sum(timings.values()) / 60:.1f} min")
    print(f"  results: {results_path}")
    print(f"  pictures: {store.pictures_dir} ({len(pictures)} files)")
    print(f"  try: openhype query {store.root} \"legs of the red chair\" --view 0")
