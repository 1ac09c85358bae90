"""Which auto-encoder layouts fail, and what in the train data tells them apart: the ceiling of many
auto-encoders beside label-free statistics of their layouts.

For every label-noise draw N (`preprocess.label_noise_seed`) and auto-encoder seed A (`autoencoder.seed`) it
runs `openhype preprocess` (once per N) and `openhype train-ae` (one process each) into OUT/noise-N/ae-A, then
scores in this process:
- the rendered ceiling (`bench_ceiling`'s: each test pixel its ground-truth region's mean-feature target),
  object and part mIoU: what a perfect field would score with that auto-encoder (needs region ids);
- the label-free statistics of `benchmarks.probes.layouts` on the train masks only (no region ids), and on
  the means of the tracks the untrained splat of the scene's points matches (`supervision.initial_tracks`,
  once per noise draw);
- a diagnosis (`diagnosis`): the worst prompts, the prompt the room's target answers most (the root's target,
  which every pixel no object covers renders) and the ceiling with that target moved to the origin.
A unit whose record OUT/noise-N/ae-A/layout.json holds the same settings is kept (a killed study goes on), and
a kept record that lacks a part of these is completed.
`--set KEY=VALUE` goes to every `train-ae` (e.g. the method under test). Prints one row per unit and, per
statistic, how well it ranks the units by ceiling (Spearman's rho). Name the CPU beside the figures.

Usage: python -m benchmarks.bench_layouts SCENE OUT [--noise 0,1,2,3,4] [--seeds 0,1,2,3] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import openhype
from benchmarks.probes.ceiling import region_targets, rendered_ceiling
from benchmarks.probes.layouts import layout_statistics, track_statistics
from openhype.core import atomic
from openhype.core.config_loader import config_from_dict
from openhype.core.errors import InputError, run_script
from openhype.core.run_store import RunStore
from openhype.stages.supervision import initial_tracks


def _checked(done, what: str) -> None:
    if done.returncode != 0:
        raise InputError(f"{what} failed (exit {done.returncode}):\n{done.stdout[-3000:]}")


def preprocess_run(scene: Path, out: Path, noise: int) -> Path:
    """OUT/noise-N/base: the scene preprocessed under label-noise draw N (kept when there)."""
    base = out / f"noise-{noise}" / "base"
    if not (base / "preprocess" / "stamp.json").exists():
        _checked(openhype("preprocess", str(scene), str(base), "--quiet",
                          "--set", f"preprocess.label_noise_seed={noise}"), f"preprocess of {base}")
    return base


def unit(scene: Path, out: Path, noise: int, seed: int, sets: list[str], tracks_of: dict[int, np.ndarray]) -> dict:
    """One auto-encoder's record: its ceiling and diagnosis, its label-free statistics (`tracks_of`: noise draw
    -> its tracks, filled here once per draw), its seconds."""
    folder = out / f"noise-{noise}" / f"ae-{seed}"
    spec = {"scene": str(scene.resolve()), "noise": noise, "seed": seed, "sets": sets}
    record_file, run = folder / "layout.json", folder / "run"
    record = json.loads(record_file.read_text()) if record_file.exists() else {}
    if record.get("spec") != spec:
        base = preprocess_run(scene, out, noise)
        if not (run / "preprocess").exists():
            shutil.rmtree(run, ignore_errors=True)
            shutil.copytree(base, run, ignore=lambda _, names: [n for n in names if n in ("autoencoder", ".lock")])
        started = time.perf_counter()
        args = [arg for value in [f"autoencoder.seed={seed}", *sets] for arg in ("--set", value)]
        _checked(openhype("train-ae", str(run), "--quiet", "--force", *args), f"train-ae of {run}")
        record = {"spec": spec, "train_ae_seconds": time.perf_counter() - started,
                  "loss": json.loads((run / "autoencoder" / "stamp.json").read_text())["info"]["best_loss"]}
    if all(key in record for key in ("ceiling", "diagnosis", "statistics", "track_statistics")):
        return record
    store = RunStore(run).require()
    config = config_from_dict(store.saved_config())
    found = diagnosis(store, config)
    record.setdefault("ceiling", found.pop("ceiling"))
    record.setdefault("diagnosis", found)
    mask_data = store.mask_data(splits=("train",))
    model, features = store.autoencoder(), mask_data.train_features()
    if "statistics" not in record:
        image_index = np.repeat(np.arange(len(mask_data.train)), [len(r) for r in mask_data.train])
        record["statistics"] = layout_statistics(model, features, image_index)
    if noise not in tracks_of:
        tracks_of[noise] = initial_tracks(store.scene(), mask_data, config.field.of("splat"), config.train)
    record["track_statistics"] = track_statistics(model, features, tracks_of[noise])
    atomic.write_json(record_file, record)
    return record


def diagnosis(store: RunStore, config) -> dict:
    """The ceiling and where its answers go wrong (needs region ids and the scene's prompts): the worst prompts,
    the prompt the room's target (the root: every pixel no object covers) answers most and how much, and the
    ceiling with the room's target at the origin (where a root belongs; a test of the cause)."""
    from openhype.outputs.evaluation3d import scene_prompts
    from openhype.query.engine import engine_for
    from openhype.query.gaussians import decode_gaussians, gaussian_relevancies

    targets = region_targets(store, config.train.root_target)
    results = rendered_ceiling(store, config, targets)
    per_prompt: dict[str, list[float]] = {}
    for entry in results["prompts"]:
        per_prompt.setdefault(entry["prompt"], []).append(entry["iou"])
    worst = sorted((float(np.mean(v)), k) for k, v in per_prompt.items())[:4]
    prompts = [label for label, _, _ in scene_prompts(store.scene())]
    engine = engine_for(store, config.query)
    room = targets[("room", 0)]
    relevancy = gaussian_relevancies(engine, decode_gaussians(engine, room[None]), prompts).cpu().numpy()[:, 0]
    at_origin = dict(targets)
    at_origin[("room", 0)] = torch.zeros_like(room)
    return {"ceiling": _object_part(results["summary"]), "worst": [[k, v] for v, k in worst],
            "room_answers": prompts[int(relevancy.argmax())], "room_relevancy": float(relevancy.max()),
            "ceiling_room_at_origin": _object_part(rendered_ceiling(store, config, at_origin)["summary"])}


def _object_part(summary: dict) -> dict[str, float]:
    return {"object": summary["object"]["miou"], "part": summary["part"]["miou"]}


def _spread(values: list[float]) -> str:
    """mean ± std (population) [min .. max]"""
    return f"{np.mean(values):.1f} ± {np.std(values):.1f} [{min(values):.1f} .. {max(values):.1f}]"


def spearman(x: list[float], y: list[float]) -> float:
    rank = lambda v: np.argsort(np.argsort(v)).astype(float)  # noqa: E731 (ties are rare in float scores)
    a, b = rank(np.asarray(x)), rank(np.asarray(y))
    return float(np.corrcoef(a, b)[0, 1]) if len(a) > 2 else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene")
    parser.add_argument("out")
    parser.add_argument("--noise", default="0,1,2,3,4")
    parser.add_argument("--seeds", default="0,1,2,3")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    scene, out = Path(args.scene), Path(args.out)
    noises = [int(v) for v in args.noise.split(",")]
    seeds = [int(v) for v in args.seeds.split(",")]
    records, tracks_of = [], {}
    for noise in noises:
        for seed in seeds:
            record = unit(scene, out, noise, seed, args.sets, tracks_of)
            records.append(record)
            found = record["diagnosis"]
            print(f"  worst prompts {', '.join(f'{k} {v:.1f}' for k, v in found['worst'])}; the room's target "
                  f"answers {found['room_answers']!r} at {found['room_relevancy']:.2f}; with the room at the "
                  f"origin {found['ceiling_room_at_origin']['object']:.1f} / "
                  f"{found['ceiling_room_at_origin']['part']:.1f}", flush=True)
            stats = " ".join(f"{k} {v:.4f}" for k, v in {**record["statistics"], **record["track_statistics"]}.items())
            print(f"noise {noise} ae {seed}: ceiling object {record['ceiling']['object']:.1f} part "
                  f"{record['ceiling']['part']:.1f}; {stats}; train-ae {record['train_ae_seconds']:.0f} s",
                  flush=True)
    objects = [r["ceiling"]["object"] for r in records]
    parts = [r["ceiling"]["part"] for r in records]
    print(f"ceiling over {len(records)} auto-encoders: object {_spread(objects)}, part {_spread(parts)}")
    moved = [r["diagnosis"]["ceiling_room_at_origin"] for r in records]
    print(f"  with the room's target at the origin: object {_spread([m['object'] for m in moved])}, "
          f"part {_spread([m['part'] for m in moved])}")
    for name in [*records[0]["statistics"], *records[0]["track_statistics"]]:
        values = [{**r["statistics"], **r["track_statistics"]}[name] for r in records]
        print(f"  {name}: Spearman rho with the object ceiling {spearman(values, objects):+.2f}, "
              f"with the part ceiling {spearman(values, parts):+.2f}")

if __name__ == "__main__":
    run_script(main)
