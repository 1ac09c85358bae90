"""Write a procedural synthetic scene (the embedded default, no download).

A room with furniture made of named parts (table, chairs, lamp, shelf, mugs, laptop), rendered by ray
casting on the CPU: RGB images, 16-bit object/part id maps, depth, nerfstudio transforms.json, a
COLMAP text model with coloured surface points, scene.json (group -> object -> part) and, for each
test view, the visible prompts with ground-truth masks and boxes. OUT is written in a temporary
folder and renamed at the end; an existing synthetic scene at OUT is replaced.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="scene folder to write")
    parser.add_argument("--seed", type=int, help="random seed (default: config synth.seed)")
    parser.add_argument("--train-views", type=int, help="training views (default: config, 48)")
    parser.add_argument("--test-views", type=int, help="test views (default: config, 12)")
    parser.add_argument("--width", type=int, help="image width in pixels (default: config, 192)")
    parser.add_argument("--height", type=int, help="image height in pixels (default: config, 144)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from openhype.stages.synth import generate_scene
    from openhype.verbs.common import resolve_config

    flags = [f"synth.{key}={value}" for key, value in (
        ("seed", args.seed), ("train_views", args.train_views), ("test_views", args.test_views),
        ("width", args.width), ("height", args.height)) if value is not None]
    config = resolve_config(args, extra_overrides=flags)
    summary = generate_scene(args.out, config.synth, progress=not args.quiet)
    print(f"synth: wrote {args.out} ({summary['views']} views at {config.synth.width}x{config.synth.height}, "
          f"{summary['objects']} objects, {summary['parts']} parts, {summary['points']} surface points, "
          f"{summary['prompts']} test prompts) in {summary['seconds']:.1f} s")
