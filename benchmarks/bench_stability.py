"""How far the figures move under what is not the method: torch threads, the CPU's kernels and the seeds.

Runs the demo's pipeline (`openhype demo`, one subprocess per variant, one after the other, on one shared
synthetic scene) into OUT/VARIANT and prints, per group of variants, the distribution (mean, std, min-max;
population std, as `compare`) of object / part mIoU, the 3D object / part mIoU, the walks' steps on the
branch and the test PSNR, and, for each pair of runs that differ in one source only, the largest
difference at every stage and the first stage where the runs part (a difference above `PARTED`).

Groups (`--groups`):
- rounding: {1, 2} torch threads x {the CPU's own, AVX2} kernels (ATEN_CPU_CAPABILITY=avx2
  MKL_ENABLE_INSTRUCTIONS=AVX2 ONEDNN_MAX_CPU_ISA=AVX2), every seed 0: the method's answer should not move;
- sources: one seed changed at a time (label noise, auto-encoder, field), 2 threads, own kernels;
- seeds: seeds 0..N-1 of all randomness at once (what `compare --seeds N` runs), 2 threads, own kernels.

A variant whose record OUT/VARIANT/stability.json was made of the same scene under the same settings is
kept, so a killed run continues where it stopped. `--set KEY=VALUE` goes to every variant (e.g.
autoencoder.precision=float32, the previous method). Name the CPU (lscpu) beside the figures.

Usage: python -m benchmarks.bench_stability OUT [--scene SCENE] [--groups rounding,sources,seeds] [--seeds 5]
       [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from benchmarks.common import AVX2_KERNELS, metrics_of
from openhype.core import atomic
from openhype.core.errors import InputError, run_script
from openhype.studies.compare import SEEDED_KEYS

# each source of randomness by name: the seeds `compare.seed_config_of` sets, in `SEEDED_KEYS`' order
SEED_KEYS = dict(zip(("noise", "autoencoder", "field"), SEEDED_KEYS, strict=True))
METRICS = ("object", "part", "3d object", "3d part", "walks", "psnr")
# a stage whose largest absolute difference exceeds this has parted (float32 rounding is ~1e-7 relative)
PARTED = 1e-3
GROUPS = ("rounding", "sources", "seeds")


def variants(groups: list[str], seeds: int) -> dict[str, tuple[str, dict[str, str], dict[str, str]]]:
    """name -> (group, environment, settings) of every run the groups need; seed 0 at 2 threads and the
    CPU's own kernels is one run, shared by the groups."""
    runs: dict[str, tuple[str, dict[str, str], dict[str, str]]] = {}
    reference = {"OMP_NUM_THREADS": "2"}
    if "rounding" in groups:
        for threads in (1, 2):
            runs[f"t{threads}"] = ("rounding", {"OMP_NUM_THREADS": str(threads)}, {})
            runs[f"t{threads}-avx2"] = ("rounding", {"OMP_NUM_THREADS": str(threads), **AVX2_KERNELS}, {})
    if "sources" in groups:
        runs.setdefault("t2", ("sources", reference, {}))
        for source, key in SEED_KEYS.items():
            runs[f"{source}-seed-1"] = ("sources", reference, {key: "1"})
    if "seeds" in groups:
        runs.setdefault("t2", ("seeds", reference, {}))
        for seed in range(1, seeds):
            runs[f"seed-{seed}"] = ("seeds", reference, {key: str(seed) for key in SEED_KEYS.values()})
    return runs


def run_variant(out: Path, scene: Path, name: str, environment: dict[str, str], settings: dict[str, str],
                common: list[str]) -> dict[str, float]:
    """Run (or keep) one variant's demo; its metrics."""
    folder, link = out / name, out / name / "scene"
    record_file = folder / "stability.json"
    spec = {"scene": str(scene.resolve()), "environment": environment, "settings": settings, "common": common}
    if record_file.exists():
        record = json.loads(record_file.read_text())
        if record.get("spec") == spec:
            return record["metrics"]
    folder.mkdir(parents=True, exist_ok=True)
    if link.is_symlink() and link.resolve() != scene.resolve():  # made for another --scene
        link.unlink()
    if not link.exists():
        link.symlink_to(scene.resolve(), target_is_directory=True)
    env = {k: v for k, v in os.environ.items() if k not in AVX2_KERNELS}
    env.update(environment)
    sets = [arg for key, value in settings.items() for arg in ("--set", f"{key}={value}")] + common
    command = [sys.executable, "-m", "openhype.cli", "demo", str(folder), "--quiet", "--force", *sets]
    print(f"[{name}] {' '.join(f'{k}={v}' for k, v in environment.items())} openhype demo {folder} "
          f"{' '.join(sets)}", flush=True)
    done = subprocess.run(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if done.returncode != 0:
        raise InputError(f"{folder}: the demo failed (exit {done.returncode}):\n{done.stdout[-3000:]}")
    metrics = metrics_of(json.loads((folder / "run" / "eval" / "splat" / "results.json").read_text()))
    atomic.write_json(record_file, {"spec": spec, "metrics": metrics})
    return metrics


def stage_arrays(run: Path) -> dict[str, np.ndarray]:
    """Every stage's output of a demo run, as arrays: crop features, the auto-encoder's latents and
    targets, the merged (consensus) targets, the splat's Gaussian centres and lifted features, and the
    lifted features composited on the first test view (comparable where the Gaussians' counts differ)."""
    import torch

    from openhype.core.run_store import RunStore

    store = RunStore(run)
    arrays = {"crop features": np.concatenate([np.load(path)["features"] for path in
                                               sorted((run / "preprocess" / "train").glob("*.npz"))])}
    latents = store.latents()
    # tangents, not the hyperboloid points: a point's coordinates grow like sinh of its radius
    arrays["auto-encoder latents"], arrays["auto-encoder targets"] = latents.tangents, latents.targets
    checkpoint = torch.load(store.checkpoint_file("splat"), map_location="cpu", weights_only=False)
    if "targets" in checkpoint:
        arrays["merged targets"] = checkpoint["targets"].numpy()
    field = store.load_field("splat")
    state = field.state_dict()
    arrays["Gaussian centres"], arrays["lifted features"] = state["gaussians.means"].numpy(), state["lifted"].numpy()
    camera = store.scene().split("test")[0].camera
    arrays["lifted features rendered"] = field.composite_values(camera, state["lifted"])[0].numpy()
    return arrays


def parting(first: dict[str, np.ndarray], second: dict[str, np.ndarray]) -> tuple[list[str], str]:
    """Per stage the largest and the mean absolute difference (or the row counts when they differ), and
    the first stage whose largest difference exceeds `PARTED`."""
    cells, parted = [], "none"
    for stage, a in first.items():
        b = second.get(stage)
        if b is None:
            cells.append(f"{stage}: missing")
            continue
        if a.shape != b.shape:
            cells.append(f"{stage}: {a.shape[0]} vs {b.shape[0]} rows")
            parted = stage if parted == "none" else parted
            continue
        gaps = np.abs(a.astype(np.float64) - b.astype(np.float64)) if a.size else np.zeros(1)
        gap = float(gaps.max())
        cells.append(f"{stage} {gap:.2g} ({gaps.mean():.2g})")
        if gap > PARTED and parted == "none":
            parted = stage
    return cells, parted


def describe(values: list[float]) -> str:
    array = np.asarray(values, dtype=np.float64)
    return f"{array.mean():6.2f} ± {array.std():4.2f} [{array.min():6.2f} .. {array.max():6.2f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", metavar="OUT")
    parser.add_argument("--scene", help="the scene (default: OUT/scene, made by `openhype synth` if missing)")
    parser.add_argument("--groups", default=",".join(GROUPS), help=f"comma-separated, of {', '.join(GROUPS)}")
    parser.add_argument("--seeds", type=int, default=5, help="seeds of the seeds group (default 5)")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="a setting for every variant")
    args = parser.parse_args()
    groups = [group.strip() for group in args.groups.split(",") if group.strip()]
    if unknown := sorted(set(groups) - set(GROUPS)):
        raise InputError(f"--groups: unknown {', '.join(unknown)} (choices: {', '.join(GROUPS)})")
    if args.seeds < 2 and "seeds" in groups:
        raise InputError(f"--seeds: the seeds group needs at least 2, got {args.seeds}")
    out = Path(args.out)
    scene = Path(args.scene) if args.scene else out / "scene"
    if not (scene / "scene.json").exists() and not (scene / "transforms.json").exists():
        if args.scene:
            raise InputError(f"{scene}: not a scene (no scene.json or transforms.json)")
        subprocess.run([sys.executable, "-m", "openhype.cli", "synth", str(scene), "--quiet"], check=True)
    common = [arg for value in args.sets for arg in ("--set", value)]
    runs = variants(groups, args.seeds)
    metrics = {name: run_variant(out, scene, name, env, sets, common) for name, (_, env, sets) in runs.items()}

    print(f"\n{out}: {len(runs)} runs of the demo's pipeline{' with ' + ' '.join(args.sets) if args.sets else ''}")
    print(f"{'group':10s} {'runs':>4s} " + " ".join(f"{m:>34s}" for m in METRICS))
    for group in groups:
        names = [name for name, (owner, _, _) in runs.items() if owner == group]
        if group != "rounding" and "t2" in runs and "t2" not in names:
            names = ["t2", *names]
        print(f"{group:10s} {len(names):4d} " + " ".join(f"{describe([metrics[n][m] for n in names]):>34s}"
                                                         for m in METRICS))
    print("\nper run: " + "; ".join(f"{name} {metrics[name]['object']:.1f} / {metrics[name]['part']:.1f}"
                                    for name in runs))

    pairs = []
    if "rounding" in groups:
        rounding = [name for name, (owner, _, _) in runs.items() if owner == "rounding"]
        pairs += [(a, b) for i, a in enumerate(rounding) for b in rounding[i + 1:]]
    if "sources" in groups:
        pairs += [("t2", f"{source}-seed-1") for source in SEED_KEYS]
    if pairs:
        print(f"\nwhere pairs of runs part (largest (mean) absolute difference per stage; parted: largest above "
              f"{PARTED}; latents as tangent vectors):")
        arrays = {name: stage_arrays(out / name / "run") for name in {n for pair in pairs for n in pair}}
        for a, b in pairs:
            cells, parted = parting(arrays[a], arrays[b])
            print(f"  {a} vs {b}: first parts at {parted}; " + ", ".join(cells))


if __name__ == "__main__":
    run_script(main)
