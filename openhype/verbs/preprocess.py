"""Masks, containment trees and crop features for every frame of a scene.

Writes RUN/preprocess (format: `openhype.core.mask_data`), RUN/run.json (the scene path) and
RUN/config.yaml. Train frames feed the auto-encoder; test frames are preprocessed separately for the
2D baseline. A second run with the same scene files and settings reuses the outputs (content hash);
a changed setting recomputes them (the previous outputs stay until the new ones are complete). An
interrupted run resumes with the images it had not finished (RUN/preprocess.staged). --executor ray
processes the images as Ray tasks: on a local Ray of --workers CPUs, or on a cluster (--ray-address
HOST:PORT; its workers must import openhype and read SCENE at the same path). The outputs are the same.

Mask generators: gt (a synthetic scene's parts, objects, groups and room), classical (weight-free
superpixel merging, any scene), sam (segment-anything; needs --set preprocess.sam_checkpoint=PATH; its
generator's preprocess.sam_points_per_side, sam_pred_iou_thresh, sam_stability_score_thresh: segment-anything's
defaults 32, 0.88, 0.95).
Encoders: label (synthetic scenes: ground-truth descriptions embedded with all-MiniLM-L6-v2 plus
noise calibrated to CLIP's similarity range), openclip (needs --set preprocess.openclip_checkpoint=PATH).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.core.config import PreprocessConfig  # the config module only: `openhype --help` stays instant
    from openhype.core.ray_session import EXECUTORS
    from representations.settings import choices

    parser.add_argument("scene", metavar="SCENE", help="scene folder (nerfstudio, COLMAP or synthetic)")
    # dest "run_dir": the CLI keeps the verb's function in args.run
    parser.add_argument("run_dir", metavar="RUN", help="run directory to write into")
    parser.add_argument("--masks", choices=choices(PreprocessConfig, "masks"),
                        help="mask generator (default: config)")
    parser.add_argument("--encoder", choices=choices(PreprocessConfig, "encoder"),
                        help="crop encoder (default: config)")
    parser.add_argument("--force", action="store_true", help="recompute even when the cache matches")
    parser.add_argument("--executor", choices=EXECUTORS, default="local",
                        help="where the images are processed: this process (default) or Ray tasks")
    parser.add_argument("--ray-address", default=None, metavar="HOST:PORT",
                        help="with --executor ray: a running cluster (default: a local Ray of --workers CPUs); its "
                             "workers must import openhype and read SCENE at the same path")
    parser.add_argument("--workers", type=int, default=None,
                        help="with --executor ray and no address: the local Ray's CPUs (default: all)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.core.run_store import RunStore
    from openhype.verbs.common import resolve_config

    store = RunStore(Path(args.run_dir))
    store.check_writable_location(Path(args.scene))
    flags = []
    if args.masks:
        flags.append(f"preprocess.masks={args.masks}")
    if args.encoder:
        flags.append(f"preprocess.encoder={args.encoder}")
    config = resolve_config(args, store, extra_overrides=flags)
    from openhype.core.data import load_scene
    from openhype.stages.preprocess import preprocess

    scene = load_scene(Path(args.scene), downscale_factor=config.preprocess.downscale_factor)
    with store.lock("preprocess"):
        result = preprocess(scene, store, config.preprocess, progress=not args.quiet, force=args.force,
                            executor=args.executor, ray_address=args.ray_address, workers=args.workers)
        store.save_config(config)
    splits = result.manifest["splits"]
    masks = sum(entry["num_masks"] for entry in splits["train"])
    state = "reused cached outputs" if result.reused else \
        f"wrote ({result.resumed} images resumed from an interrupted run)" if result.resumed else "wrote"
    print(f"preprocess: {state} {store.preprocess_dir} ({len(splits['train'])} train / {len(splits['test'])} test "
          f"images, {masks} train masks; masks: {result.manifest['mask_generator']['name']}; "
          f"encoder: {result.manifest['encoder']['name']}; key {result.cache_key[:12]})")
