"""Load a scene (nerfstudio, COLMAP or synthetic), check it, and summarise it.

Every image is checked (exists, readable, size matches its camera) and every pose must be rigid;
bad input stops with one line naming the file. Prints the format, frame counts per split,
intrinsics and the scene box; --out also writes the summary as JSON (nothing is written on error).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", metavar="SCENE", help="scene folder, or a transforms.json file")
    parser.add_argument("--out", metavar="FILE.json", help="also write the summary here")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.core import atomic
    from openhype.core.data import load_scene
    from openhype.core.data.frame import SPLITS

    scene = load_scene(Path(args.scene))
    init = scene.scene_init()
    first = scene.frames[0].camera
    summary = {
        "root": str(scene.root), "source": scene.source,
        "frames": {split: len(scene.split(split)) for split in SPLITS},
        "first_camera": {"fx": first.fx, "fy": first.fy, "cx": first.cx, "cy": first.cy,
                         "width": first.width, "height": first.height},
        "points": 0 if scene.points is None else int(len(scene.points)),
        "bounds_min": init.bounds_min.tolist(), "bounds_max": init.bounds_max.tolist(),
    }
    if scene.synthetic is not None:
        summary["objects"] = [o.label for o in scene.synthetic.objects]
        summary["parts"] = [p.label for p in scene.synthetic.parts]
    if args.out:
        atomic.write_json(args.out, summary)
    print(f"scene-info: {scene.source} scene at {scene.root}: {summary['frames']['train']} train / "
          f"{summary['frames']['test']} test frames at {first.width}x{first.height}, "
          f"{summary['points']} points")
