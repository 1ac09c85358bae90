"""Load a scene (nerfstudio / instant-ngp, COLMAP or synthetic), check it, and summarise it.

Every image is checked (exists, readable, size matches its camera) and every pose must be rigid;
bad input stops with one line naming the file. Prints the format, frame counts per split, the size
the images are worked at, each distinct lens (camera model and distortion, and the pinhole camera it is
undistorted into), the frames skipped for want of an image, and the scene box; --out also writes the
summary as JSON (nothing is written on error).
"""

from __future__ import annotations

import argparse

LENSES_PRINTED = 3  # distinct lenses printed (all are in --out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", metavar="SCENE", help="scene folder, or a transforms.json file")
    parser.add_argument("--downscale-factor", type=int, default=1, metavar="N",
                        help="read the images downscaled N times in images_N (nerfstudio's folders; default 1)")
    parser.add_argument("--out", metavar="FILE.json", help="also write the summary as JSON here")


def _lenses(scene) -> list[dict]:
    """The distinct lenses of the scene's frames, in frame order, with how many frames use each."""
    found: dict = {}
    for frame in scene.frames:
        camera = frame.camera
        pinhole = {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
                   "width": camera.width, "height": camera.height}
        key = frame.lens if frame.lens is not None else tuple(pinhole.values())
        if key not in found:
            found[key] = {"model": "PINHOLE" if frame.lens is None else frame.lens.model,
                          "distortion": {} if frame.lens is None else frame.lens.distortion,
                          "pinhole": pinhole, "frames": 0}
        found[key]["frames"] += 1
    return list(found.values())


def _describe(lens: dict) -> str:
    pinhole = lens["pinhole"]
    focal = f"fx {pinhole['fx']:.6g}, fy {pinhole['fy']:.6g}, cx {pinhole['cx']:.6g}, cy {pinhole['cy']:.6g}"
    if not lens["distortion"]:
        return f"{lens['model']} (no distortion) {focal}, {lens['frames']} frame(s)"
    distortion = " ".join(f"{name}={value:.6g}" for name, value in lens["distortion"].items())
    return f"{lens['model']} {distortion}, undistorted into a pinhole camera {focal}, {lens['frames']} frame(s)"


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.core import atomic
    from openhype.core.data import load_scene
    from openhype.core.data.frame import SPLITS

    scene = load_scene(Path(args.scene), downscale_factor=args.downscale_factor)
    init = scene.scene_init()
    first = scene.frames[0].camera
    lenses = _lenses(scene)
    summary = {
        "root": str(scene.root), "source": scene.source,
        "frames": {split: len(scene.split(split)) for split in SPLITS},
        "first_camera": {"fx": first.fx, "fy": first.fy, "cx": first.cx, "cy": first.cy,
                         "width": first.width, "height": first.height},
        "downscale_factor": scene.downscale_factor, "lenses": lenses, "missing_frames": scene.missing,
        "points": 0 if scene.points is None else int(len(scene.points)),
        "bounds_min": init.bounds_min.tolist(), "bounds_max": init.bounds_max.tolist(),
    }
    if scene.synthetic is not None:
        summary["objects"] = [o.label for o in scene.synthetic.objects]
        summary["parts"] = [p.label for p in scene.synthetic.parts]
    if args.out:
        atomic.write_json(args.out, summary)
    resized = f", resized on read: no images_{scene.downscale_factor} folder" if scene.frames[0].resized_from else ""
    scale = f" (the images downscaled {scene.downscale_factor} times{resized})" if scene.downscale_factor > 1 else ""
    print(f"scene-info: {scene.source} scene at {scene.root}: {summary['frames']['train']} train / "
          f"{summary['frames']['test']} test frames at {first.width}x{first.height}{scale}, "
          f"{summary['points']} points")
    for lens in lenses[:LENSES_PRINTED]:
        print(f"  camera: {_describe(lens)}")
    if len(lenses) > LENSES_PRINTED:
        print(f"  ... {len(lenses) - LENSES_PRINTED} more distinct cameras")
    if scene.missing:
        print(f"  skipped: {len(scene.missing)} listed frame(s) without an image: {', '.join(scene.missing[:5])}"
              + (", ..." if len(scene.missing) > 5 else ""))
