"""Preprocessing throughput: images per second for each mask generator and each crop encoder.

    .venv/bin/python benchmarks/bench_preprocess.py [--scene DIR] [--views N] [--width W --height H]
                                                    [--sam-checkpoint PATH --sam-model-type vit_h]

Without --scene a small synthetic scene is generated in a temporary folder. Generators are timed
alone (masks only), encoders on the ground-truth masks of the same images (features only), and one
full pass (gt + label: masks, tree, features) per image. OpenCLIP runs with random weights (the
speed does not depend on the weights); SAM runs only when a checkpoint is given (`bench_real_models.py`
measures SAM ViT-B / ViT-H with random weights at a capture's own size). Prints numbers.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from openhype.core.config import PreprocessConfig, SynthConfig
from openhype.core.data import load_scene
from openhype.core.errors import run_script
from openhype.stages.encoders import build_encoder
from openhype.stages.encoders.label import LabelEncoder, sentence_model
from openhype.stages.masks import build_mask_generator
from openhype.stages.preprocess import process_image


def timed(label: str, count: int, work) -> None:
    start = time.perf_counter()
    extra = work()
    seconds = time.perf_counter() - start
    print(f"{label:<34} {count / seconds:8.2f} img/s  ({seconds:6.2f} s for {count} images{extra or ''})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene")
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--height", type=int, default=96)
    parser.add_argument("--openclip-images", type=int, default=2, help="images for the (slow on CPU) OpenCLIP run")
    parser.add_argument("--sam-checkpoint")
    parser.add_argument("--sam-model-type", default="vit_h")
    args = parser.parse_args()

    temporary = None
    if args.scene is None:
        from openhype.stages.synth.generate import generate_scene

        temporary = tempfile.TemporaryDirectory()
        args.scene = str(Path(temporary.name) / "scene")
        generate_scene(args.scene, SynthConfig(train_views=args.views, test_views=1, width=args.width,
                                               height=args.height), progress=False)
    scene = load_scene(args.scene)
    frames = scene.split("train")[: args.views]
    images = [scene.load_image(f) for f in frames]
    import torch

    print(f"scene {args.scene}: {len(frames)} images {images[0].shape[1]}x{images[0].shape[0]}, "
          f"torch threads {torch.get_num_threads()}")

    kinds = ["gt", "classical"] + (["sam"] if args.sam_checkpoint else [])
    gt_masks = []
    for kind in kinds:
        config = PreprocessConfig(masks=kind, sam_checkpoint=args.sam_checkpoint, sam_model_type=args.sam_model_type)
        generator = build_mask_generator(config, scene)
        results = []

        def run_generator(generator=generator, results=results):
            for image, frame in zip(images, frames):
                results.append(generator.generate(image, frame))
            return f", {sum(len(r) for r in results) / len(results):.1f} masks/img"

        timed(f"masks: {kind}", len(images), run_generator)
        if kind == "gt":
            gt_masks = results
    if not args.sam_checkpoint:
        print("masks: sam                         skipped (give --sam-checkpoint)")

    sentence_model()  # load once, outside the timing
    label = LabelEncoder()
    timed("encoder: label (gt masks)", len(images),
          lambda: [label.encode_crops(i, m) for i, m in zip(images, gt_masks)] and None)
    clip = build_encoder({"kind": "openclip", "model": "ViT-B-16", "checkpoint": "random"})
    count = min(args.openclip_images, len(images))
    timed(f"encoder: openclip ViT-B-16 ({clip.device})", count,
          lambda: f", {sum(len(m) for m in gt_masks[:count]) * 2} crops"
          if [clip.encode_crops(i, m) for i, m in zip(images[:count], gt_masks[:count])] else None)

    generator = build_mask_generator(PreprocessConfig(), scene)
    encoder = LabelEncoder()  # one per run, as `preprocess` does (it caches clean embeddings)
    timed("full image: gt + tree + label", len(images),
          lambda: [process_image(i, f, "train", generator, encoder, scene.synthetic, 20)
                   for i, f in zip(images, frames)] and None)
    if temporary is not None:
        temporary.cleanup()


if __name__ == "__main__":
    run_script(main)
