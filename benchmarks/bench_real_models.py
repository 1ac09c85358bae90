"""The real models' path at its real cost: SAM's masks and OpenCLIP's features per image, with the real
architectures (SAM ViT-B and ViT-H, OpenCLIP ViT-B-16) and random weights, through the product's own loaders.

    python -m benchmarks.bench_real_models SCENE OUT [--models vit_b,vit_h] [--images 3]
        [--points-per-side 32] [--preprocess [--preprocess-images N] [--workers 2]]

Weights: none can be downloaded, so for each SAM model type a checkpoint of random weights (segment-anything's
registry builds the architecture without one; torch seed 0) is written once to OUT/checkpoints/sam_TYPE_random.pth
and reused; the product loads it exactly as a user's file (preprocess.sam_checkpoint), and OpenCLIP runs with
preprocess.openclip_checkpoint=random. The cost does not depend on the weights (SAM's image encoder always
sees a 1024 px image, its decoder points_per_side^2 prompts, OpenCLIP two 224 px crops per mask); what the
weights decide is how many masks SAM keeps. A random SAM predicts an IoU near 0.1 and a stability of 0, so
segment-anything's filters (0.88, 0.95) keep no mask and preprocess refuses the image; the benchmark opens
them (preprocess.sam_pred_iou_thresh=-1e9, sam_stability_score_thresh=0) and SAM keeps what its box NMS keeps
of nearly identical random masks: few, where a trained SAM keeps about 100 on a photograph (SA-1B's mean).
So the masks per image stand beside the seconds, and OpenCLIP's cost is also given per mask and at 100 masks.

Per model, in a process of its own (its peak RSS is the model's): for each of the first --images train images
(the scene's own size), the seconds of SAM's masks, of the containment tree and of OpenCLIP's encoding of the
masks the tree keeps; masks before and after the tree. With --preprocess, the whole
`openhype preprocess SCENE RUN --masks sam --encoder openclip` of the scene (or of its first
--preprocess-images frames with an image: a nerfstudio/instant-ngp scene only) with --executor local and with
--executor ray --workers N, each run alone under /usr/bin/time (its %M: the largest process it waited for, so
under Ray the driver or a worker, not their sum). The record goes to OUT/real_models.json; a markdown table
naming the CPU is printed. Set OMP_NUM_THREADS to the cores the run may use (it is recorded).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.common import cpu_name
from openhype.core.errors import InputError, run_script

SAM_TYPES = ("vit_b", "vit_h")
SA1B_MASKS_PER_IMAGE = 100  # the SAM paper's SA-1B: 1.1B masks on 11M images
OPEN_FILTERS = {"sam_pred_iou_thresh": -1e9, "sam_stability_score_thresh": 0.0}


def random_sam_checkpoint(folder: Path, model_type: str) -> Path:
    """FOLDER/sam_TYPE_random.pth: segment-anything's `model_type` architecture with random weights (seed 0),
    written once (atomically) and reused."""
    path = folder / f"sam_{model_type}_random.pth"
    if not path.is_file():
        import torch
        from segment_anything import sam_model_registry

        folder.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(0)
        partial = path.with_suffix(".partial")
        torch.save(sam_model_registry[model_type]().state_dict(), partial)
        partial.replace(path)
    return path


def sam_settings(checkpoint: Path, model_type: str, points_per_side: int) -> dict[str, Any]:
    """The preprocess settings of the benchmark's SAM run (the product's keys, as --set would give them)."""
    return {"sam_checkpoint": str(checkpoint), "sam_model_type": model_type, "sam_points_per_side": points_per_side,
            **OPEN_FILTERS}


def measure_model(scene_dir: str, checkpoint: str, model_type: str, images: int, points_per_side: int) -> dict:
    """Per image of the first `images` train frames: seconds of SAM's masks, the tree and OpenCLIP's features,
    masks before and after the tree; and this process's peak RSS (run it in a process of its own)."""
    import torch

    from openhype.core.config import PreprocessConfig
    from openhype.core.data import load_scene
    from openhype.stages.encoders import encoder_from_config
    from openhype.stages.masks import build_mask_generator
    from openhype.stages.preprocess import cleaned_masks

    config = PreprocessConfig(masks="sam", encoder="openclip", openclip_checkpoint="random", device="cpu",
                              **sam_settings(Path(checkpoint), model_type, points_per_side))
    scene = load_scene(Path(scene_dir))
    frames = scene.split("train")[:images]
    started = time.perf_counter()
    generator = build_mask_generator(config, scene)
    encoder = encoder_from_config(config)
    loading = time.perf_counter() - started
    rows = []
    for frame in frames:
        image = scene.load_image(frame)
        start = time.perf_counter()
        mask_set = generator.generate(image, frame)
        masked = time.perf_counter()
        if len(mask_set) == 0:
            raise InputError(f"{frame.name}: SAM {model_type} kept no masks even with its filters open")
        kept, _ = cleaned_masks(mask_set, frame.name, config.min_mask_pixels)
        treed = time.perf_counter()
        encoder.encode_crops(image, kept)
        encoded = time.perf_counter()
        rows.append({"image": frame.name, "width": int(image.shape[1]), "height": int(image.shape[0]),
                     "masks": len(mask_set), "kept": len(kept), "sam_s": masked - start, "tree_s": treed - masked,
                     "openclip_s": encoded - treed})
        print(f"{model_type} {frame.name}: {len(mask_set)} masks ({len(kept)} kept) SAM {masked - start:.1f} s, "
              f"OpenCLIP {encoded - treed:.1f} s", flush=True)
    return {"model_type": model_type, "points_per_side": points_per_side, "loading_s": loading,
            "torch_threads": torch.get_num_threads(), "images": rows,
            "peak_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def summary(measured: dict) -> dict:
    """Medians over the images of `measured` (a `measure_model` record), OpenCLIP per mask and at SA-1B's mean."""
    rows = measured["images"]
    per_mask = statistics.median(row["openclip_s"] / row["kept"] for row in rows)
    return {"sam_s": statistics.median(row["sam_s"] for row in rows),
            "tree_s": statistics.median(row["tree_s"] for row in rows),
            "openclip_s": statistics.median(row["openclip_s"] for row in rows),
            "masks": statistics.mean(row["masks"] for row in rows),
            "kept": statistics.mean(row["kept"] for row in rows),
            "openclip_s_per_mask": per_mask, "openclip_s_at_sa1b": per_mask * SA1B_MASKS_PER_IMAGE,
            "peak_gib": measured["peak_gib"]}


def in_own_process(*args: Any) -> dict:
    """`measure_model(*args)` in a fresh process, so that its peak RSS is this model's alone."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(measure_model, args)


def first_frames(scene: Path, count: int, folder: Path) -> Path:
    """FOLDER: SCENE's transforms.json with its first `count` frames whose image exists, the rest of SCENE linked."""
    transforms = scene / "transforms.json"
    if not transforms.is_file():
        raise InputError(f"--preprocess-images: {transforms}: not found (a nerfstudio or instant-ngp scene only)")
    meta = json.loads(transforms.read_text())
    frames = [frame for frame in meta.get("frames", []) if (scene / frame["file_path"]).is_file()][:count]
    folder.mkdir(parents=True, exist_ok=True)
    for entry in scene.iterdir():
        link = folder / entry.name
        if entry.name != "transforms.json" and not link.exists():
            link.symlink_to(entry.resolve())
    meta = {key: value for key, value in meta.items() if key not in ("train_filenames", "val_filenames",
                                                                       "test_filenames")}
    (folder / "transforms.json").write_text(json.dumps({**meta, "frames": frames}, indent=1))
    return folder


def timed_preprocess(scene: Path, run: Path, settings: dict, executor: str, workers: int) -> dict:
    """Seconds, peak RSS (GiB) and exit code of one `openhype preprocess` under /usr/bin/time."""
    command = ["/usr/bin/time", "-f", "TIME %e %M", sys.executable, "-m", "openhype.cli", "preprocess", str(scene),
               str(run), "--masks", "sam", "--encoder", "openclip", "--force", "--quiet", "--executor", executor,
               "--set", "preprocess.openclip_checkpoint=random", "--set", "preprocess.device=cpu"]
    command += [part for key, value in settings.items() for part in ("--set", f"preprocess.{key}={value}")]
    if executor == "ray":
        command += ["--workers", str(workers)]
    done = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    timing = [line for line in done.stdout.splitlines() if line.startswith("TIME ")]
    seconds, peak = (float(timing[-1].split()[1]), int(timing[-1].split()[2]) / 2**20) if timing else (None, None)
    tail = "\n".join(line for line in done.stdout.splitlines() if not line.startswith("TIME "))[-600:]
    entries = []
    if done.returncode == 0:
        from openhype.core.run_store import RunStore

        manifest = json.loads((RunStore(run).preprocess_dir / "manifest.json").read_text())
        entries = [entry for split in manifest["splits"].values() for entry in split]
    return {"executor": executor, "workers": workers if executor == "ray" else 1, "seconds": seconds,
            "peak_gib": peak, "exit": done.returncode, "tail": tail, "images": len(entries),
            "masks_per_image": sum(entry["num_masks"] for entry in entries) / len(entries) if entries else None}


def table(record: dict) -> str:
    """The record as markdown: per image per model, then the whole preprocess runs."""
    lines = [f"CPU: {record['cpu']}, OMP_NUM_THREADS={record['threads']}, scene {record['scene']}", "",
             "| SAM | image | points | masks (kept by the tree) | SAM s/image | tree s/image | OpenCLIP s/image "
             f"| OpenCLIP s/mask | OpenCLIP s at {SA1B_MASKS_PER_IMAGE} masks | peak RSS |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for model_type, entry in record["models"].items():
        first, s = entry["images"][0], entry["summary"]
        lines.append(f"| {model_type} | {first['width']}x{first['height']} | {entry['points_per_side']}^2 "
                     f"| {s['masks']:.1f} ({s['kept']:.1f}) | {s['sam_s']:.1f} | {s['tree_s']:.2f} "
                     f"| {s['openclip_s']:.1f} "
                     f"| {s['openclip_s_per_mask']:.2f} | {s['openclip_s_at_sa1b']:.0f} | {s['peak_gib']:.2f} GiB |")
    if record.get("preprocess"):
        lines += ["", "| SAM | images | masks/image | executor | seconds | s/image | peak RSS | exit |",
                  "|---|---|---|---|---|---|---|---|"]
        for model_type, runs in record["preprocess"].items():
            for run in runs:
                done = run["exit"] == 0 and run["seconds"] is not None
                per = f"{run['seconds'] / run['images']:.1f}" if done and run["images"] else ""
                masks = f"{run['masks_per_image']:.1f}" if run["masks_per_image"] is not None else ""
                seconds = f"{run['seconds']:.0f}" if run["seconds"] is not None else ""
                peak = f"{run['peak_gib']:.2f} GiB" if run["peak_gib"] is not None else ""
                executor = run["executor"] + (f" --workers {run['workers']}" if run["executor"] == "ray" else "")
                lines.append(f"| {model_type} | {run['images'] or ''} | {masks} | {executor} | {seconds} | {per} "
                             f"| {peak} | {run['exit']} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene", metavar="SCENE")
    parser.add_argument("out", metavar="OUT")
    parser.add_argument("--models", default=",".join(SAM_TYPES), help="SAM model types, comma-separated")
    parser.add_argument("--images", type=int, default=3, help="train images measured per model")
    parser.add_argument("--points-per-side", type=int, default=32, help="SAM's prompt grid (segment-anything: 32)")
    parser.add_argument("--preprocess", action="store_true", help="also time the whole preprocess, local and Ray")
    parser.add_argument("--preprocess-images", type=int, default=None, help="the preprocess runs' first N frames")
    parser.add_argument("--workers", type=int, default=2, help="the Ray run's --workers")
    args = parser.parse_args()
    models = [model.strip() for model in args.models.split(",") if model.strip()]
    if not models or any(model not in SAM_TYPES for model in models):
        raise InputError(f"--models: {args.models!r}: give some of {', '.join(SAM_TYPES)}")
    if args.images < 1 or args.points_per_side < 1 or args.workers < 1 or (args.preprocess_images or 1) < 1:
        raise InputError("--images, --points-per-side, --workers and --preprocess-images must be at least 1")
    scene, out = Path(args.scene).resolve(), Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    record: dict[str, Any] = {"cpu": cpu_name(), "threads": os.environ.get("OMP_NUM_THREADS"), "scene": str(scene),
                              "models": {}, "preprocess": {}, "preprocess_images": args.preprocess_images}
    for model in models:
        checkpoint = random_sam_checkpoint(out / "checkpoints", model)
        measured = in_own_process(str(scene), str(checkpoint), model, args.images, args.points_per_side)
        record["models"][model] = {**measured, "summary": summary(measured)}
        print(f"{model}: {json.dumps(record['models'][model]['summary'])}", flush=True)
    if args.preprocess:
        source = first_frames(scene, args.preprocess_images, out / f"scene-first{args.preprocess_images}") \
            if args.preprocess_images else scene
        for model in models:
            settings = sam_settings(random_sam_checkpoint(out / "checkpoints", model), model, args.points_per_side)
            record["preprocess"][model] = [
                timed_preprocess(source, out / "runs" / f"{model}-{executor}", settings, executor, args.workers)
                for executor in ("local", "ray")]
            print(f"{model} preprocess: {json.dumps(record['preprocess'][model])}", flush=True)
    (out / "real_models.json").write_text(json.dumps(record, indent=1))
    print(table(record))


if __name__ == "__main__":
    run_script(main)
