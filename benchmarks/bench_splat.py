"""Benchmark of the splat field on the CPU (prints numbers; not a test).

1. Forward + backward time per iteration of `rasterize` at 20k Gaussians, 35 channels
   (RGB + 32 features) and depth, for 128² and 256² images, and the ratio to the dense reference
   of `representations/splat/dense_reference.py` (timed on a band of rows and scaled to the image: it
   evaluates every Gaussian at every pixel, so its cost per row is uniform).
   Scene: 20k Gaussians initialised INRIA-style (KD-tree scales) from points on the surface of a
   cube [-1, 1]³ seen from 3.5 units, opacities uniform in [0.1, 0.9].
   Then thread scaling at 128²: the same timing at 1, 2, 4, ... torch threads (up to
   os.cpu_count()). `--baseline REV` also times the compositor of git revision REV
   (`representations/splat/composite.py` there) alternately with today's in the same process,
   so a before/after comparison sees the same machine load. Like the console script, the benchmark
   has glibc keep freed blocks (`openhype.core.allocator`) unless `--default-malloc` is given.
2. RGB-only training of the splat field on a synthetic scene (`openhype synth`), test PSNR and time.

Usage: python benchmarks/bench_splat.py [--part timing|psnr|all] [--threads N] [--baseline REV]
       [--scene DIR] [--steps N] [--dense-iters N] [--default-malloc]
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import time
import types
from pathlib import Path

# Idle OpenMP workers sleep instead of spinning: on a shared 2-core machine spinning workers take
# the core from the main thread, and 2 threads ran ~30x slower than 1 (set it to ACTIVE to compare).
# It must be set before torch loads its OpenMP runtime.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402 (after the OpenMP setting)

import representations.splat.rasterize as rasterize_module  # noqa: E402
from openhype.core.allocator import keep_freed_memory  # noqa: E402
from openhype.core.errors import run_script
from representations.splat import compiled  # noqa: E402
from representations.splat.dense_reference import dense_rasterize  # noqa: E402
from representations.splat.gaussians import gaussians_from_points  # noqa: E402
from representations.splat.rasterize import rasterize  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

CURRENT = "today"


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


def baseline_composite(revision: str):
    """`composite` of representations/splat/composite.py at a git revision, loaded as a module."""
    source = subprocess.run(["git", "show", f"{revision}:representations/splat/composite.py"], cwd=ROOT,
                            check=True, capture_output=True, text=True).stdout
    module = types.ModuleType(f"composite_at_{revision}")
    exec(compile(source, f"{revision}:representations/splat/composite.py", "exec"), module.__dict__)
    return module.composite


def time_variants(variants: dict, params, view, K, size, repeats: int = 5) -> dict[str, dict]:
    """Wall and CPU seconds of `repeats` iterations per compositor variant (name -> composite),
    run alternately so that each sees the same machine load; rasterize's compositor is swapped."""
    original = rasterize_module.composite
    results = {name: {"wall": [], "cpu": []} for name in variants}
    try:
        for name, composite in variants.items():  # warm-up
            rasterize_module.composite = composite
            results[name]["n_pairs"] = iteration(params, view, K, size)["n_pairs"]
        for _ in range(repeats):
            for name, composite in variants.items():
                rasterize_module.composite = composite
                start, start_cpu = time.perf_counter(), time.process_time()
                iteration(params, view, K, size)
                results[name]["wall"].append(time.perf_counter() - start)
                results[name]["cpu"].append(time.process_time() - start_cpu)
    finally:
        rasterize_module.composite = original
    return results


def summary(result: dict) -> str:
    wall = sorted(result["wall"])
    return (f"wall best {wall[0]:.3f} s, median {wall[len(wall) // 2]:.3f} s, "
            f"CPU time best {min(result['cpu']):.3f} s")


def scaling_threads() -> list[int]:
    """1, 2, 4, ... up to os.cpu_count() (and it), always 1 and 2."""
    most = max(2, os.cpu_count() or 1)
    counts = [1, 2]
    while counts[-1] * 2 <= most:
        counts.append(counts[-1] * 2)
    return counts if counts[-1] == most else [*counts, most]


def thread_scaling(variants: dict, size: int = 128) -> None:
    params = cube_surface_scene(20_000, 35)
    view, K = camera(size)
    threads = torch.get_num_threads()
    print(f"thread scaling, 20k Gaussians {size}x{size} (os.cpu_count() = {os.cpu_count()}):", flush=True)
    try:
        first = {}
        for count in scaling_threads():
            torch.set_num_threads(count)
            for name, result in time_variants(variants, params, view, K, size).items():
                best = min(result["wall"])
                first.setdefault(name, best)
                label = "" if len(variants) == 1 else f"{name:>10s} "
                print(f"  {label}{count:2d} threads: {summary(result)}  (speed-up {first[name] / best:.2f}x)",
                      flush=True)
    finally:
        torch.set_num_threads(threads)


def timing(dense_iters: int, dense_rows: int, variants: dict) -> None:
    """Fwd+bwd timings of every variant (name -> composite; CURRENT first, then a baseline)."""
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}")
    baseline = next((name for name in variants if name != CURRENT), None)
    for size in (128, 256):
        params = cube_surface_scene(20_000, 35)
        view, K = camera(size)
        results = time_variants(variants, params, view, K, size)
        for name, result in results.items():
            label = "" if len(variants) == 1 else f"[{name}] "
            print(f"{label}rasterize fwd+bwd  20k Gaussians  {size}x{size}  35 ch + depth: {summary(result)}  "
                  f"({result['n_pairs']} composited pairs)", flush=True)
        if baseline:
            ratio = min(results[baseline]["wall"]) / min(results[CURRENT]["wall"])
            print(f"  {ratio:.2f}x faster than {baseline} (best wall times, same process)", flush=True)
        median = sorted(results[CURRENT]["wall"])[len(results[CURRENT]["wall"]) // 2]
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
    from openhype.core.config import FieldConfig
    from openhype.core.data import load_scene
    from openhype.stages.training import evaluate_psnr, train_field
    from representations.registry import build_field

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
    parser.add_argument("--baseline", default=None, metavar="REV",
                        help="also time the compositor of this git revision, alternately in the same process")
    parser.add_argument("--no-scaling", action="store_true", help="skip the thread-scaling timings")
    parser.add_argument("--default-malloc", action="store_true",
                        help="leave glibc's malloc as it is (the console script keeps freed blocks: core.allocator)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    kept = False if args.default_malloc else keep_freed_memory()
    malloc = "freed blocks kept for reuse (openhype.core.allocator)" if kept else "glibc defaults"
    print(f"malloc: {malloc}; pair list: "
          f"{'compiled kernel' if compiled.kernel() is not None else 'torch path'} (today's compositor)", flush=True)
    if args.part in ("timing", "all"):
        variants = {CURRENT: rasterize_module.composite}
        if args.baseline:
            variants[args.baseline] = baseline_composite(args.baseline)
        timing(args.dense_iters, args.dense_rows, variants)
        if not args.no_scaling:
            thread_scaling(variants)
    if args.part in ("psnr", "all"):
        if args.scene is None:
            parser.error("--scene is needed for the PSNR run (make one with `openhype synth DIR`)")
        psnr_run(args.scene, args.steps)


if __name__ == "__main__":
    run_script(main)
