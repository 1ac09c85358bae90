"""A splat trained on a distorted capture (undistorted on load) against one trained on the same views taken
through the pinhole camera the undistortion produces: the test-view PSNR of each and their difference.

The synthetic room is rendered once at a wide field of view and 3x the size (`openhype synth`), and both
captures are resampled from those renders the same way (3x3 samples a pixel, bilinear): OUT/distorted through
an OPENCV lens (k1 k2 p1 p2) written as a nerfstudio transforms.json, OUT/pinhole through the pinhole camera
`Lens.pinhole()` gives that lens (what `load_scene` undistorts it into). Same poses, split and initial points.
OUT/undistorted is the distorted capture as `load_scene` reads it, written back as a pinhole capture (the same
pixels and cameras). Then the same RGB-only splat training (`train_field`, no feature supervision, seed 0)
on each, and `evaluate_psnr` on its test views. The distorted capture must train as its undistorted copy
does (the intrinsics used everywhere). Against the pinhole capture it also carries a second bilinear
resampling, a smoother image (the image agreement printed). Name the CPU beside the figures.

Usage: python -m benchmarks.bench_distortion OUT [--steps 1000] [--k1 -0.15]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image

from benchmarks.common import openhype
from openhype.core.config import Config
from openhype.core.data import load_scene
from openhype.core.data.lens import Lens
from openhype.core.errors import InputError, run_script
from openhype.stages.training import evaluate_psnr, train_field
from representations.registry import build_field

WIDTH, HEIGHT, FOV_DEG = 192, 144, 70.0  # the demo's capture
SOURCE_SCALE, SOURCE_FOV_DEG = 3, 110.0  # the renders both captures are resampled from
SAMPLES = 3  # per pixel side


def source_scene(out: Path) -> Path:
    source = out / "source"
    if not (source / "transforms.json").exists():
        done = openhype("synth", str(source), "--width", str(WIDTH * SOURCE_SCALE), "--height",
                        str(HEIGHT * SOURCE_SCALE), "--quiet", "--set", f"synth.horizontal_fov_deg={SOURCE_FOV_DEG}")
        if done.returncode != 0:
            raise InputError(f"synth failed:\n{done.stdout[-2000:]}")
    return source


def resample(image: np.ndarray, meta: dict, rays: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 of the source render `image` seen along `rays` (HEIGHT * WIDTH * SAMPLES², 2 normalised)."""
    u = rays[:, 0] * meta["fl_x"] + meta["cx"] - 0.5  # cv2: pixel centres at 0
    v = rays[:, 1] * meta["fl_y"] + meta["cy"] - 0.5
    # one row of the map per image row (cv2 takes maps under 32767 a side)
    values = cv2.remap(image.astype(np.float32), u.reshape(HEIGHT, -1).astype(np.float32),
                       v.reshape(HEIGHT, -1).astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    values = values.reshape(HEIGHT, WIDTH, SAMPLES * SAMPLES, 3).mean(2)
    return np.clip(np.rint(values), 0, 255).astype(np.uint8)


def pixel_samples() -> np.ndarray:
    """(HEIGHT * WIDTH * SAMPLES², 2) sample positions in COLMAP's pixel convention, pixel by pixel."""
    offsets = (np.arange(SAMPLES) + 0.5) / SAMPLES
    v, u, dv, du = np.meshgrid(np.arange(HEIGHT), np.arange(WIDTH), offsets, offsets, indexing="ij")
    return np.stack([(u + du).ravel(), (v + dv).ravel()], 1).astype(np.float64)


def write_capture(source: Path, target: Path, rays: np.ndarray, camera: dict) -> None:
    """A nerfstudio capture at `target`: every source frame resampled along `rays`, `camera`'s keys."""
    if (target / "transforms.json").exists():
        return
    meta = json.loads((source / "transforms.json").read_text())
    partial = target.with_name(target.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    (partial / "images").mkdir(parents=True)
    for frame in meta["frames"]:
        image = np.array(Image.open(source / frame["file_path"]).convert("RGB"))
        Image.fromarray(resample(image, meta, rays)).save(partial / frame["file_path"])
    shutil.copy(source / meta["ply_file_path"], partial / meta["ply_file_path"])
    kept = {key: meta[key] for key in ("train_filenames", "val_filenames", "test_filenames", "ply_file_path")
            if key in meta}
    (partial / "transforms.json").write_text(json.dumps({**camera, "w": WIDTH, "h": HEIGHT, **kept,
                                                         "frames": meta["frames"]}))
    partial.rename(target)


def write_undistorted(distorted: Path, target: Path) -> None:
    """The distorted capture as `load_scene` reads it (undistorted on load), written as a pinhole capture: the
    same pixels and cameras, no lens left to undistort."""
    if (target / "transforms.json").exists():
        return
    scene = load_scene(distorted)
    meta = json.loads((distorted / "transforms.json").read_text())
    camera = scene.frames[0].camera
    partial = target.with_name(target.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    (partial / "images").mkdir(parents=True)
    for frame, listed in zip(scene.frames, meta["frames"]):
        Image.fromarray(np.asarray(scene.load_image(frame))).save(partial / listed["file_path"])
    shutil.copy(distorted / meta["ply_file_path"], partial / meta["ply_file_path"])
    lens_keys = ("camera_model", "fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2")
    (partial / "transforms.json").write_text(json.dumps({
        **{k: v for k, v in meta.items() if k not in lens_keys}, "camera_model": "PINHOLE",
        "fl_x": camera.fx, "fl_y": camera.fy, "cx": camera.cx, "cy": camera.cy}))
    partial.rename(target)


def image_agreement(first: Path, second: Path) -> float:
    """Mean PSNR (dB) between the test images of two captures of the same frames."""
    a, b = load_scene(first), load_scene(second)
    values = []
    for one, other in zip(a.split("test"), b.split("test")):
        error = (np.asarray(a.load_image(one), dtype=np.float64) - np.asarray(b.load_image(other))) / 255.0
        values.append(-10 * np.log10(np.mean(error ** 2)))
    return float(np.mean(values))


def trained_psnr(scene_path: Path, steps: int) -> tuple[float, float]:
    """Test PSNR of an RGB-only splat trained `steps` steps on the capture, and the seconds it took."""
    scene = load_scene(scene_path)
    torch.manual_seed(0)
    field = build_field("splat", Config().field.of("splat"), scene.scene_init())
    started = time.perf_counter()
    train_field(field, scene, steps, seed=0, progress=True)
    return evaluate_psnr(field, scene, "test"), time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out")
    parser.add_argument("--steps", type=int, default=Config().train.steps)
    parser.add_argument("--k1", type=float, default=-0.15)
    args = parser.parse_args()
    out = Path(args.out)
    source = source_scene(out)
    focal = WIDTH / (2 * np.tan(np.radians(FOV_DEG) / 2))
    params = (focal, focal, WIDTH / 2, HEIGHT / 2, args.k1, 0.02, 0.001, -0.001)
    lens = Lens.checked("OPENCV", WIDTH, HEIGHT, params, "the benchmark's lens")
    samples = pixel_samples()
    distorted_rays = np.asarray(lens.camera().cam_from_img(samples), dtype=np.float64)
    fx, fy, cx, cy = lens.pinhole()
    pinhole_rays = (samples - [cx, cy]) / [fx, fy]
    write_capture(source, out / "distorted", distorted_rays,
                  {"camera_model": "OPENCV", "fl_x": params[0], "fl_y": params[1], "cx": params[2], "cy": params[3],
                   "k1": params[4], "k2": params[5], "p1": params[6], "p2": params[7]})
    write_capture(source, out / "pinhole", pinhole_rays,
                  {"camera_model": "PINHOLE", "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy})
    write_undistorted(out / "distorted", out / "undistorted")
    agreement = image_agreement(out / "undistorted", out / "pinhole")
    print(f"the loader's undistorted images against the pinhole captures: {agreement:.1f} dB (their two "
          "bilinear resamplings against one)", flush=True)
    figures = {}
    for name in ("pinhole", "undistorted", "distorted"):
        figures[name] = trained_psnr(out / name, args.steps)
        print(f"{name}: test PSNR {figures[name][0]:.2f} dB ({args.steps} steps, {figures[name][1]:.0f} s)",
              flush=True)
    print(f"lens OPENCV k1={args.k1} k2=0.02 p1=0.001 p2=-0.001 at {WIDTH}x{HEIGHT} (pinhole f={fx:.1f}, {fy:.1f}); "
          f"distorted - undistorted (the same pixels, written as a pinhole capture): "
          f"{figures['distorted'][0] - figures['undistorted'][0]:+.2f} dB; distorted - pinhole (resampled once): "
          f"{figures['distorted'][0] - figures['pinhole'][0]:+.2f} dB")


if __name__ == "__main__":
    run_script(main)
