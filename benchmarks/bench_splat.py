"""Benchmark of the splat field on the CPU (prints numbers; not a test).

1. Forward + backward time per iteration of `rasterize` at 20k Gaussians, 35 channels
   (RGB + 32 features) and depth, for 128² and 256² images, and the ratio to the dense reference
   of `representations/splat/dense_reference.py` (timed on a band of rows and scaled to the image: it
   evaluates every Gaussian at every pixel, so its cost per row is uniform).
   Scene: 20k Gaussians initialised INRIA-style (KD-tree scales) from points on the surface of a
   cube [-1, 1]³ seen from 3.5 units, opacities uniform in [0.1, 0.9].
2. RGB-only training of the splat field on a synthetic scene (`openhype synth`), test PSNR and time.

Usage: python benchmarks/bench_splat.py [--part timing|psnr|all] [--scene DIR] [--steps N] [--dense-iters N]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from representations.splat.dense_reference import dense_rasterize  # noqa: E402
from representations.splat.gaussians import gaussians_from_points  # noqa: E402
from representations.splat.rasterize import rasterize  # noqa: E402


def cube_surface_scene(n: int, channels: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    points = torch.rand(n, 3, generator=g) * 2 - 1
    axis = torch.randint(0, 3, (n,), generator=g)
    side = torch.randint(0, 2, (n,), generator=g).float() * 2 - 1
    points[torch.arange(n), axis] = side
    gaussians = gaussians_from_points(points, torch.rand(n, 3, generator=g), 0, 0)
    opacities = torch.rand(n, generator=g) * 0.8 + 0.1
    colors = torch.rand(n, channels, generator=g)
    params = [gaussians.means, gaussians.quats, gaussians.log_scales, opacities, colors]
    return [p.clone().requires_grad_() for p in params]


def camera(size: int):
    focal = 1.2 * size
    K = torch.tensor([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1.0]])
    angle = 0.5
    view = torch.eye(4)  # rotated about y by `angle`, cube centre 3.5 units ahead
    view[0, 0], view[0, 2], view[2, 0], view[2, 2] = math.cos(angle), math.sin(angle), -math.sin(angle), math.cos(angle)
    view[2, 3] = 3.5
    return view, K


def iteration(params, view, K, size):
    means, quats, log_scales, opacities, colors = params
    image, alpha, depth, meta = rasterize(means, quats, log_scales.exp(), opacities, colors, view, K, size, size)
    (image.sum() + alpha.sum() + depth.sum()).backward()
    return meta


def dense_iteration(params, view, K, size, rows, band=4):
    """The dense reference over the first `rows` pixel rows (all rows when rows >= size)."""
    means, quats, log_scales, opacities, colors = params
    for first in range(0, min(rows, size), band):
        image, alpha, depth = dense_rasterize(means, quats, log_scales.exp(), opacities, colors, view, K,
                                              size, size, rows=(first, min(size, first + band)))
        (image.sum() + alpha.sum() + depth.sum()).backward()


def timing(dense_iters: int, dense_rows: int) -> None:
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for size in (128, 256):
        params = cube_surface_scene(20_000, 35)
        view, K = camera(size)
        meta = iteration(params, view, K, size)  # warm-up
        times, cpu = [], []
        for _ in range(5):
            start, start_cpu = time.perf_counter(), time.process_time()
            iteration(params, view, K, size)
            times.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
        best, median = min(times), sorted(times)[len(times) // 2]
        line = (f"rasterize fwd+bwd  20k Gaussians  {size}x{size}  35 ch + depth: wall best {best:.3f} s, "
                f"median {median:.3f} s, CPU time best {min(cpu):.3f} s  ({meta['n_pairs']} composited pairs)")
        print(line, flush=True)
        if dense_iters > 0:
            rows = min(dense_rows, size)
            start = time.perf_counter()
            for _ in range(dense_iters):
                dense_iteration(params, view, K, size, rows)
            # Per-pixel cost of the dense reference is uniform, so a band of rows extrapolates.
            dense = (time.perf_counter() - start) / dense_iters * size / rows
            print(f"  dense reference {size}x{size}: {dense:.1f} s per iteration (timed on {rows} rows, "
                  f"scaled to {size}) -> ratio {dense / median:.0f}x", flush=True)


def psnr_run(scene_dir: str, steps: int) -> None:
    from openhype.config import FieldConfig
    from openhype.data import load_scene
    from openhype.training import evaluate_psnr, train_field
    from representations.base import build_field

    scene = load_scene(scene_dir)
    config = FieldConfig().splat
    field = build_field("splat", config, scene.scene_init())
    print(f"scene {scene_dir}: {len(scene.split('train'))} train / {len(scene.split('test'))} test views, "
          f"{field.num_gaussians} initial Gaussians, {steps} steps", flush=True)
    start = time.perf_counter()
    history = train_field(field, scene, steps, seed=0, progress=False)
    seconds = time.perf_counter() - start
    value = evaluate_psnr(field, scene, "test")
    verdict = "PASS" if value >= 25.0 else "FAIL"
    print(f"RGB-only training: test PSNR {value:.2f} dB ({verdict}: >= 25 dB) after {steps} steps in "
          f"{seconds:.0f} s ({seconds / steps:.3f} s/step), {field.num_gaussians} Gaussians, "
          f"final loss {history['rgb_loss'][-1]:.4f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("timing", "psnr", "all"), default="all")
    parser.add_argument("--scene", default=None, help="synthetic scene folder (made with `openhype synth`)")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--dense-iters", type=int, default=1)
    parser.add_argument("--dense-rows", type=int, default=8, help="rows the dense reference is timed on")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (on a shared 2-core machine 2 threads oversubscribe badly)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.part in ("timing", "all"):
        timing(args.dense_iters, args.dense_rows)
    if args.part in ("psnr", "all"):
        if args.scene is None:
            parser.error("--scene is needed for the PSNR run (make one with `openhype synth DIR`)")
        psnr_run(args.scene, args.steps)


if __name__ == "__main__":
    main()
