"""Comparative runs: every field (and selected ablations) on one scene, with shared preprocessing.

Convention: `OUT/seed-S/` is one run directory per encoder noise seed S (its preprocessing and
auto-encoder are shared by every row of that seed); fields live in `OUT/seed-S/field/KIND[-ABLATION]`.
A row is a field with the full method (hyperbolic targets extrapolated to the boundary, geodesic loss,
softmax aggregation), an ablation of one of those choices, or the 2D baseline (no 3D field). Metrics are
averaged over seeds (mean and standard deviation). Training ablations are trained for every field.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from openhype import atomic
from openhype.config import Config
from openhype.errors import InputError
from openhype.pipeline import Run, evaluate_baseline_2d, evaluate_run, train_run_autoencoder, train_run_field
from openhype.run_dir import RunPaths
from representations.base import registered_fields

# ablation name -> training-config change (None: an aggregation ablation, no retraining)
TRAINING_ABLATIONS = {"no-extrapolation": {"target": "latent"}, "tangent-mse": {"feature_loss": "tangent_mse"}}
AGGREGATION_ABLATIONS = {"max": "max", "mean": "mean", "sum": "sum"}
ABLATIONS = tuple(TRAINING_ABLATIONS) + tuple(AGGREGATION_ABLATIONS)

METRICS = ("object_miou", "object_acc", "part_miou", "part_acc", "overall_miou", "overall_acc", "psnr",
           "train_s", "query_ms_per_view", "field_megabytes")


def row_metrics(results: dict[str, Any]) -> dict[str, float | None]:
    summary = results["summary"]
    return {
        "object_miou": summary["object"]["miou"], "object_acc": summary["object"]["acc"],
        "part_miou": summary["part"]["miou"], "part_acc": summary["part"]["acc"],
        "overall_miou": summary["overall"]["miou"], "overall_acc": summary["overall"]["acc"],
        "psnr": results.get("psnr"), "train_s": results["timings"].get("train_s"),
        "query_ms_per_view": results["timings"].get("query_ms_per_view"),
        "field_megabytes": results.get("field_megabytes"),
    }


def _check(fields: list[str], ablations: list[str]) -> None:
    unknown = [f for f in fields if f not in registered_fields()]
    if not fields or unknown:
        raise InputError(f"--fields: unknown {', '.join(unknown) or '(none given)'} "
                         f"(registered: {', '.join(registered_fields())})")
    unknown = [a for a in ablations if a not in ABLATIONS]
    if unknown:
        raise InputError(f"--ablations: unknown {', '.join(unknown)} (choose from {', '.join(ABLATIONS)})")


def _seed_run(out: Path, config: Config, seed: int) -> Run:
    preprocess = dataclasses.replace(config.preprocess, label_noise_seed=seed)
    return Run(RunPaths(out / f"seed-{seed}"), dataclasses.replace(config, preprocess=preprocess))


def run_compare(scene_path: Path, out: Path, config: Config, fields: list[str], ablations: list[str],
                baseline: bool = True, seeds: int = 1, progress: bool = True) -> dict[str, Any]:
    """Run every row for every seed; write OUT/compare.json and OUT/compare.md; return the table."""
    from openhype.data import load_scene
    from openhype.preprocess import preprocess
    from openhype.verbs.common import write_resolved_config

    _check(fields, ablations)
    if seeds < 1:
        raise InputError(f"--seeds: must be at least 1, got {seeds}")
    scene = load_scene(scene_path)
    aggregations = ("softmax",) + tuple(AGGREGATION_ABLATIONS[a] for a in ablations if a in AGGREGATION_ABLATIONS)
    per_seed: dict[str, list[dict[str, Any]]] = {}
    for seed in range(seeds):
        run = _seed_run(out, config, seed)
        preprocess(scene, run.paths, run.config.preprocess, progress=progress)
        write_resolved_config(run.paths, run.config)
        train_run_autoencoder(run, progress=progress)
        for kind in fields:
            train_run_field(run, kind, progress=progress)
            for name, results in evaluate_run(run, kind, aggregations, progress).items():
                label = kind if name == "softmax" else f"{kind} ({name} aggregation)"
                per_seed.setdefault(label, []).append(row_metrics(results))
            for ablation in [a for a in ablations if a in TRAINING_ABLATIONS]:
                train_config = dataclasses.replace(run.config.train, **TRAINING_ABLATIONS[ablation])
                variant_run = run.with_config(dataclasses.replace(run.config, train=train_config))
                train_run_field(variant_run, kind, progress=progress, variant=ablation)
                results = evaluate_run(variant_run, kind, progress=progress, variant=ablation)["softmax"]
                per_seed.setdefault(f"{kind} ({ablation})", []).append(row_metrics(results))
        if baseline:
            for name, results in evaluate_baseline_2d(run, aggregations, progress).items():
                label = "2D baseline" if name == "softmax" else f"2D baseline ({name} aggregation)"
                per_seed.setdefault(label, []).append(row_metrics(results))
    table = {"scene": str(scene_path), "seeds": seeds, "encoder": run.mask_data.encoder_name,
             "rows": [{"name": name, **_mean_std(values)} for name, values in per_seed.items()],
             "per_seed": per_seed}
    atomic.write_json(out / "compare.json", table)
    atomic.write_text(out / "compare.md", compare_markdown(table))
    return table


def _mean_std(values: list[dict[str, Any]]) -> dict[str, Any]:
    summary = {}
    for metric in METRICS:
        numbers = [v[metric] for v in values if v.get(metric) is not None]
        summary[metric] = ({"mean": float(np.mean(numbers)), "std": float(np.std(numbers))}
                           if numbers else None)
    return summary


def compare_markdown(table: dict[str, Any]) -> str:
    """The comparison table as Markdown (mean ± std over seeds where there are several)."""
    headers = ["row", "object mIoU", "object acc", "part mIoU", "part acc", "overall mIoU", "overall acc",
               "test PSNR (dB)", "train (s)", "query (ms/view)", "field (MB)"]
    lines = [f"# Comparison on `{table['scene']}`", "",
             f"Encoder: {table['encoder']}. Seeds of the encoder noise: {table['seeds']}. IoU and accuracy in "
             "percent; 'field (MB)' is the size of the trained field's parameters and buffers.", "",
             "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for row in table["rows"]:
        cells = [row["name"]]
        for metric in METRICS:
            value = row[metric]
            if value is None:
                cells.append("–")
            elif table["seeds"] > 1:
                cells.append(f"{value['mean']:.1f} ± {value['std']:.1f}")
            else:
                cells.append(f"{value['mean']:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
