"""Comparative runs: every field (and selected ablations) on one scene, with shared preprocessing.

Convention: `OUT/seed-S/` is one run directory per seed S, which draws every source of randomness
(`seed_config_of`: label noise, auto-encoder, field; a config that sets one of them itself is refused,
`refuse_seeded`, sweep's too; its preprocessing and auto-encoder are shared by every row of that seed); fields
live in `OUT/seed-S/field/KIND[-ABLATION]`. A row is a field with the configured method (by default:
hyperbolic targets extrapolated to the boundary and merged across views, tangent-space MSE, softmax
aggregation), an ablation, or the 2D baseline (no 3D field). A training ablation fixes what the field is
supervised with, by which loss and whether the views' targets are merged first (`SUPERVISION_ABLATIONS`, the
rows of the paper's "NeRF supervision" table and this project's choices); an aggregation ablation re-scores
the same field. Rows carry the name of the paper's row where it has one. Metrics are averaged over seeds (mean
and standard deviation). Training ablations are trained for every field. Each finished unit of work (a field
or ablation with its rows, the 2D baseline) is recorded in `OUT/seed-S/compare/UNIT.json` (the run store's
compare records) with the config it ran under and the digest of the auto-encoder it used, so a compare that is
killed keeps what it finished, and running it again with the same settings redoes only the rest.
Preprocessing, the auto-encoder and trained fields are reused through their own stamps (a unit whose record is
lost re-evaluates a field that is still current). `prepare_run` (the shared stages of a run directory) and
`run_unit` (one `Unit` of one run directory) are the two steps every comparative command is made of;
`openhype.studies.sweep` calls them too.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from openhype.core import atomic
from openhype.core.config import Config
from openhype.core.config_loader import changed_settings, keyed_dict
from openhype.core.data import load_scene
from openhype.core.errors import InputError
from openhype.core.run_store import BASELINE_2D, RunStore, stamp_key
from openhype.outputs.evaluation import evaluate_baseline_2d, evaluate_field
from openhype.outputs.evaluation3d import evaluate_3d
from openhype.query.engine import renders_language
from openhype.stages.autoencoder_training import train_run_autoencoder
from openhype.stages.preprocess import preprocess
from openhype.stages.training import finished_is_current, train_run_field
from representations.registry import kind_has_gaussians, registered_fields

# ablation name -> the train settings it fixes: what the field is supervised with (train.target), by which
# loss (train.feature_loss), and whether the views' targets are merged first (train.consensus, and in
# which space)
SUPERVISION_ABLATIONS = {
    "clip": {"target": "clip", "feature_loss": "tangent_mse", "consensus": "none"},  # queried without traversal
    "hyp-tangent": {"target": "latent", "feature_loss": "tangent_mse", "consensus": "none"},
    "hyperbolic": {"target": "latent", "feature_loss": "geodesic", "consensus": "none"},
    "extrapolated-geodesic": {"target": "extrapolated", "feature_loss": "geodesic", "consensus": "none"},  # the paper
    "extrapolated-tangent-mse": {"target": "extrapolated", "feature_loss": "tangent_mse", "consensus": "none"},
    "matched-consensus": {"target": "extrapolated", "feature_loss": "tangent_mse", "consensus": "matched",
                          "consensus_space": "features"},
    "target-consensus": {"target": "extrapolated", "feature_loss": "tangent_mse", "consensus": "matched",
                         "consensus_space": "targets"},
    "angle-norm": {"target": "extrapolated", "feature_loss": "angle_norm", "consensus": "none"},
    # fields with Gaussians only: each Gaussian's own feature anchored to the targets it covers in training
    "gaussian-anchor": {"gaussian_anchor": 1.0},
    "geodesic-at-radius": {"target": "extrapolated", "feature_loss": "geodesic_at_radius", "consensus": "none"},
    # the default with the paper's geodesic loss in place of the tangent MSE (the consensus kept)
    "geodesic-loss": {"feature_loss": "geodesic"},
    # the default with the matched masks weighted by their pixels in the consensus
    "area-consensus": {"consensus_weight": "area"},
    # the default with the views matched at full resolution instead of half
    "full-res-matching": {"consensus_match_scale": 1.0},
    # the previous default: every view matched against every other (not its nearest views) and each mask
    # averaged with its direct matches (not its track)
    "all-pairs-matching": {"consensus_neighbours": 0, "consensus_sets": "matches"},
}
# ablation name -> the query settings it fixes: the same trained field scored another way
QUERY_ABLATIONS = {"pixel-path": {"path": "pixels"},  # every pixel's geodesic decoded: the exact path
                   "gaussian-path": {"path": "gaussians"}}  # the Gaussians decoded once, relevancy composited
GAUSSIAN_ABLATIONS = ("gaussian-anchor", "pixel-path", "gaussian-path")  # rows only fields with Gaussians have
AGGREGATION_ABLATIONS = {"max": "max", "mean": "mean", "sum": "sum"}
# ablation name -> the auto-encoder settings it fixes: each field trained again on another auto-encoder, in a
# run directory of its own (OUT/seed-S/autoencoder-ablations/NAME, the seed's preprocessing hard-linked):
# the boundary term on every mask, the track copies (docs/results/layouts.md)
AUTOENCODER_ABLATIONS = {"ae-boundary-all": {"boundary_weight": 1.0, "boundary_masks": "all"},
                         "ae-track-copies": {"track_copies": True}}
ABLATIONS = tuple(SUPERVISION_ABLATIONS) + tuple(QUERY_ABLATIONS) + tuple(AGGREGATION_ABLATIONS) + \
    tuple(AUTOENCODER_ABLATIONS)
# the rows of the paper's tables (NeRF supervision, path aggregation, 2D vs 3D)
PAPER_ROWS = {"clip": "CLIP", "hyp-tangent": "Hyp. Tan.", "hyperbolic": "Hyperbolic",
              "extrapolated-geodesic": "+ Extrap.", "max": "Max", "mean": "Mean", "sum": "Sum",
              "2d": "2D (mask hierarchy + features on the test views)"}

METRICS = ("object_miou", "object_acc", "part_miou", "part_acc", "overall_miou", "overall_acc", "psnr",
           "train_s", "query_ms_per_view", "field_megabytes")
# the 3D metric on a field's Gaussians (synthetic scenes): lifted and learned features, every Gaussian and
# those of opacity > 0.1 (`openhype.outputs.evaluation3d`), and the seconds of the lift
METRICS_3D = ("object_miou_3d", "part_miou_3d", "object_miou_3d_opaque", "part_miou_3d_opaque",
              "object_miou_3d_learned", "part_miou_3d_learned", "lift_s", "walk_steps_on_branch_3d")
# the walk fidelity of the test views' labelled pixels (`openhype.outputs.walk_fidelity`), percent
METRICS_WALKS = ("walk_steps_on_branch", "walk_clean", "walk_finest_is_part", "walk_coarsest_is_object")
ALL_METRICS = METRICS + METRICS_3D + METRICS_WALKS


def metrics_3d(store: RunStore, config: Config, name: str) -> dict[str, float | None]:
    """The `METRICS_3D` of field NAME (one with Gaussians, on a synthetic scene): the 3D metric with the lifted
    and with the learned per-Gaussian features."""
    values: dict[str, float | None] = {}
    for source, suffix in (("lifted", ""), ("learned", "_learned")):
        query = dataclasses.replace(config.query, gaussian_features=source)
        results = evaluate_3d(store, dataclasses.replace(config, query=query), name)
        for group in ("object", "part"):
            values[f"{group}_miou_3d{suffix}"] = results["summary"][group]["miou"]
            if not suffix:
                values[f"{group}_miou_3d_opaque"] = results["opaque"]["summary"][group]["miou"]
        if not suffix:
            values["walk_steps_on_branch_3d"] = results["walks"]["steps_on_branch"]
    values["lift_s"] = (store.train_info(name).get("lift") or {}).get("seconds")
    return values


def row_metrics(results: dict[str, Any]) -> dict[str, float | None]:
    summary = results["summary"]
    return {
        "object_miou": summary["object"]["miou"], "object_acc": summary["object"]["acc"],
        "part_miou": summary["part"]["miou"], "part_acc": summary["part"]["acc"],
        "overall_miou": summary["overall"]["miou"], "overall_acc": summary["overall"]["acc"],
        "psnr": results.get("psnr"), "train_s": results["timings"].get("train_s"),
        "query_ms_per_view": results["timings"].get("query_ms_per_view"),
        "field_megabytes": results.get("field_megabytes"),
        **{f"walk_{key}": (results.get("walks") or {}).get(key)
           for key in ("steps_on_branch", "clean", "finest_is_part", "coarsest_is_object")},
    }


def ablation_config(config: Config, kind: str, ablation: str, encoder_dim: int) -> Config:
    """The config of a supervision ablation of field `kind` (a clip field renders the encoder's width)."""
    settings = SUPERVISION_ABLATIONS[ablation]
    train = dataclasses.replace(config.train, **settings)
    field = config.field.replace(kind, feature_dim=encoder_dim) if settings.get("target") == "clip" else config.field
    return dataclasses.replace(config, train=train, field=field)


def paper_row(config: Config, ablation: str | None, aggregation: str = "softmax") -> str:
    """The paper's name of a row ('' where it has none): the supervision first, then the aggregation."""
    if ablation is None:  # the configured method: named by what it is
        supervision = next((name for name, settings in SUPERVISION_ABLATIONS.items()
                            if all(getattr(config.train, key) == value for key, value in settings.items())), None)
    else:
        supervision = ablation
    names = [PAPER_ROWS.get(supervision, "")] if supervision else [""]
    if aggregation != "softmax":
        names.append(PAPER_ROWS.get(aggregation, ""))
    elif names == ["+ Extrap."]:
        names.append("Softmax")
    return ", ".join(name for name in names if name)


def _check(fields: list[str], ablations: list[str]) -> None:
    unknown = [f for f in fields if f not in registered_fields()]
    if not fields or unknown:
        raise InputError(f"--fields: unknown {', '.join(unknown) or '(none given)'} "
                         f"(registered: {', '.join(registered_fields())})")
    unknown = [a for a in ablations if a not in ABLATIONS]
    if unknown:
        raise InputError(f"--ablations: unknown {', '.join(unknown)} (choose from {', '.join(ABLATIONS)})")


# the settings `seed_config_of` draws with the seed: every source of randomness of a run
SEEDED_KEYS = ("preprocess.label_noise_seed", "autoencoder.seed", "train.seed")
SEEDED_BY = "set by --seeds (seed S draws with S)"  # why a study (compare, sweep) takes no value for them


def seed_config_of(config: Config, seed: int) -> Config:
    """The config of seed `seed`: every source of randomness drawn with it (`SEEDED_KEYS`: the label
    encoder's noise, the auto-encoder's initialisation and batch order, the field's initialisation and
    view order), so the spread over seeds is the method's, not one draw's. Seed 0 sets them all to 0, the defaults."""
    return dataclasses.replace(config, preprocess=dataclasses.replace(config.preprocess, label_noise_seed=seed),
                               autoencoder=dataclasses.replace(config.autoencoder, seed=seed),
                               train=dataclasses.replace(config.train, seed=seed))


def refuse_seeded(config: Config) -> None:
    """`InputError` naming the first of `SEEDED_KEYS` that `config` sets to other than seed 0's value (the
    default): a study (compare, sweep) draws them with each seed, and would replace the value silently."""
    unseeded = seed_config_of(config, 0)
    for key in SEEDED_KEYS:
        section, name = key.split(".")
        value = getattr(getattr(config, section), name)
        if value != getattr(getattr(unseeded, section), name):
            raise InputError(f"{key}={value}: {SEEDED_BY}; leave it out of --set and --config")


@dataclasses.dataclass(frozen=True)
class Unit:
    """One unit of work of a run directory: field `kind` (trained into field/KIND[-VARIANT]) or, with
    `kind` None, the 2D baseline, evaluated under `config` with each of `aggregations`; its rows are
    named from `label` (one per aggregation) and recorded in RUN/compare/NAME.json."""

    name: str
    config: Config
    aggregations: tuple[str, ...] = ("softmax",)
    kind: str | None = None
    variant: str | None = None
    label: str = ""
    with_3d: bool = True  # a query ablation scores the same Gaussians: its 3D metric is the field's own


@dataclasses.dataclass(frozen=True)
class UnitResult:
    """The rows of a unit (row label -> metrics), whether they came from its record, and the seconds."""

    rows: dict[str, dict]
    recorded: bool
    seconds: float


def prepare_run(scene: Any, store: RunStore, config: Config, progress: bool = True) -> bool:
    """The stages a run directory's units share: preprocess and the auto-encoder (each reused through its
    stamp); writes RUN/config.yaml. The caller holds the store's lock. Returns whether both were reused."""
    preprocessed = preprocess(scene, store, config.preprocess, progress=progress)
    store.save_config(config)
    autoencoder = train_run_autoencoder(store, config, progress=progress)
    return preprocessed.reused and autoencoder["reused"]


def run_unit(store: RunStore, unit: Unit, progress: bool = True) -> UnitResult:
    """Run one unit of a prepared run directory (`prepare_run`), or take its rows from its record; the
    caller holds the store's lock."""
    started = time.perf_counter()
    if unit.kind is None:
        compute = lambda store_, config, aggregations: _baseline_rows(store_, config, aggregations, progress)
    else:
        compute = lambda store_, config, aggregations: _field_rows(store_, config, aggregations, unit.kind,
                                                                   progress, unit.variant, unit.label,
                                                                   unit.with_3d)
    rows, recorded = _recorded(store, unit.config, unit.name, unit.aggregations, compute)
    return UnitResult(rows, recorded, time.perf_counter() - started)


def compare_units(config: Config, fields: list[str], ablations: list[str], baseline: bool,
                  encoder_dim: int) -> list[Unit]:
    """The units of one seed's run directory, in the order of the table's rows."""
    aggregations = ("softmax",) + tuple(AGGREGATION_ABLATIONS[a] for a in ablations if a in AGGREGATION_ABLATIONS)
    units = []
    for kind in fields:
        offered = [a for a in ablations if a not in GAUSSIAN_ABLATIONS or kind_has_gaussians(kind)]
        units.append(Unit(kind, config, aggregations, kind, label=kind))
        units += [Unit(RunStore.field_name(kind, ablation), ablation_config(config, kind, ablation, encoder_dim),
                       ("softmax",), kind, ablation, f"{kind} ({ablation})")
                  for ablation in offered if ablation in SUPERVISION_ABLATIONS]
        units += [Unit(f"{kind}-{ablation}", dataclasses.replace(
                           config, query=dataclasses.replace(config.query, **QUERY_ABLATIONS[ablation])),
                       ("softmax",), kind, None, f"{kind} ({ablation})", with_3d=False)
                  for ablation in offered if ablation in QUERY_ABLATIONS]
    if baseline:
        units.append(Unit(BASELINE_2D, config, aggregations, label="2D baseline"))
    return units


def run_compare(scene_path: Path, out: Path, config: Config, fields: list[str], ablations: list[str],
                baseline: bool = True, seeds: int = 1, progress: bool = True) -> dict[str, Any]:
    """Run every row for every seed; write OUT/compare.json and OUT/compare.md; return the table."""
    _check(fields, ablations)
    refuse_seeded(config)
    if seeds < 1:
        raise InputError(f"--seeds: must be at least 1, got {seeds}")
    scene = load_scene(scene_path)
    per_seed: dict[str, list[dict[str, Any]]] = {}
    encoder = None
    for seed in range(seeds):
        store, seed_config = RunStore(out / f"seed-{seed}"), seed_config_of(config, seed)
        with store.lock("compare"):
            prepare_run(scene, store, seed_config, progress)
            encoder_dim = store.mask_data(splits=()).encoder_dim
            rows: dict[str, dict] = {}
            for unit in compare_units(seed_config, fields, ablations, baseline, encoder_dim):
                rows.update(run_unit(store, unit, progress).rows)
            for ablation in [a for a in ablations if a in AUTOENCODER_ABLATIONS]:
                rows.update(autoencoder_ablation_rows(scene, store, seed_config, fields, ablation, progress))
        encoder = store.mask_data(splits=()).encoder_name
        for label, metrics in rows.items():
            per_seed.setdefault(label, []).append(metrics)
    table = {"scene": str(scene_path), "seeds": seeds, "encoder": encoder, "settings": changed_settings(config),
             "rows": [{"name": name, "paper": values[0].get("paper", ""), **mean_std(values)}
                      for name, values in per_seed.items()],
             "per_seed": per_seed}
    atomic.write_json(out / "compare.json", table)
    atomic.write_text(out / "compare.md", compare_markdown(table))
    return table


def autoencoder_ablation_rows(scene: Any, store: RunStore, config: Config, fields: list[str], ablation: str,
                              progress: bool = True) -> dict[str, dict]:
    """Each field's row on the auto-encoder `AUTOENCODER_ABLATIONS[ablation]` fixes, in the run directory
    STORE/autoencoder-ablations/ABLATION: `store`'s preprocessing hard-linked into it (so reused through its
    stamp, not made again), its own auto-encoder and fields. The caller holds `store`'s lock."""
    sub = RunStore(store.root / "autoencoder-ablations" / ablation)
    ablated = dataclasses.replace(config, autoencoder=dataclasses.replace(config.autoencoder,
                                                                          **AUTOENCODER_ABLATIONS[ablation]))
    with sub.lock("compare"):
        current = sub.preprocess_stamp() if sub.preprocess_dir.is_dir() else None
        if current is None or current.digest != store.preprocess_stamp().digest:
            with atomic.atomic_dir(sub.preprocess_dir) as staging:
                shutil.copytree(store.preprocess_dir, staging, copy_function=atomic.link_or_copy,
                                dirs_exist_ok=True)
        prepare_run(scene, sub, ablated, progress)
        rows: dict[str, dict] = {}
        for kind in fields:
            rows.update(run_unit(sub, Unit(kind, ablated, ("softmax",), kind, label=f"{kind} ({ablation})"),
                                 progress).rows)
    return rows


def _row_label(base: str, aggregation: str) -> str:
    return base if aggregation == "softmax" else f"{base} ({aggregation} aggregation)"


def _baseline_rows(store: RunStore, config: Config, aggregations: tuple[str, ...], progress: bool) -> dict[str, dict]:
    """Evaluate the 2D baseline: one row per aggregation."""
    return {_row_label("2D baseline", name): {**row_metrics(results),
                                               "paper": ", ".join(filter(None, [PAPER_ROWS["2d"],
                                                                                PAPER_ROWS.get(name, "")]))}
            for name, results in evaluate_baseline_2d(store, config, aggregations, progress).items()}


def _field_rows(store: RunStore, config: Config, aggregations: tuple[str, ...], kind: str, progress: bool,
                variant: str | None = None, label: str = "", with_3d: bool = True) -> dict[str, dict]:
    """Train field `kind` (or its variant `variant`) and evaluate it: one row per aggregation, the first with
    the 3D metric (`with_3d`, fields with Gaussians on synthetic scenes). A field finished under these very
    settings is reused (units that differ only in query settings share it); one of other settings is
    replaced (`force`)."""
    name = store.field_name(kind, variant)
    train_run_field(store, config, kind, variant=variant, progress=progress,
                    force=not finished_is_current(store, config, kind, variant))
    ablation = variant if variant in SUPERVISION_ABLATIONS else None
    rows = {_row_label(label or name, aggregation): {**row_metrics(results),
                                                     "paper": paper_row(config, ablation, aggregation)}
            for aggregation, results in evaluate_field(store, config, kind, variant, aggregations, progress).items()}
    if with_3d and kind_has_gaussians(kind) and store.scene().synthetic is not None and \
            not renders_language(store, name):  # a field of encoder features has no geodesic to score
        rows[_row_label(label or name, "softmax")].update(metrics_3d(store, config, name))
    return rows


def _recorded(store: RunStore, config: Config, unit: str, aggregations: tuple[str, ...],
              compute: Callable[[RunStore, Config, tuple[str, ...]], dict[str, dict]]) -> tuple[dict[str, dict], bool]:
    """The rows of one unit of work and whether they were recorded: recorded ones when its record was
    written under the same config, aggregations and auto-encoder (whose stamp covers the preprocessed
    masks), else `compute(store, config, aggregations)` now, and recorded. The record's key is a stamp key
    (`run_store.stamp_key`) of those settings and that input, as every artifact of the run is keyed."""
    autoencoder = store.autoencoder_stamp()
    settings = json.loads(json.dumps({"config": keyed_dict(config), "aggregations": list(aggregations)}, default=str))
    inputs = {"autoencoder": autoencoder.digest if autoencoder else ""}
    key = stamp_key(settings, inputs)
    recorded = store.compare_record(unit)
    if recorded is not None and recorded.get("key") == key and isinstance(recorded.get("rows"), dict):
        return dict(recorded["rows"]), True
    rows = compute(store, config, aggregations)
    store.save_compare_record(unit, {"key": key, "settings": settings, "inputs": inputs, "rows": rows})
    return dict(rows), False


def mean_std(values: list[dict[str, Any]]) -> dict[str, Any]:
    """metric -> {"mean", "std"} (population std) over rows of `row_metrics`, None where no row has it."""
    summary = {}
    for metric in ALL_METRICS:
        numbers = [v[metric] for v in values if v.get(metric) is not None]
        summary[metric] = ({"mean": float(np.mean(numbers)), "std": float(np.std(numbers))}
                           if numbers else None)
    return summary


def _settings_line(settings: dict[str, Any]) -> str:
    if not settings:
        return "Settings: the defaults."
    return "Settings other than the defaults: " + ", ".join(f"`{key}={value}`" for key, value in settings.items()) + "."


EXTRA_HEADERS = {"object_miou_3d": "3D object mIoU", "part_miou_3d": "3D part mIoU",
              "object_miou_3d_opaque": "3D object, opacity > 0.1", "part_miou_3d_opaque": "3D part, opacity > 0.1",
              "object_miou_3d_learned": "3D object, learned features",
              "part_miou_3d_learned": "3D part, learned features",
              "lift_s": "lift (s)", "walk_steps_on_branch_3d": "3D walk steps on branch",
              "walk_steps_on_branch": "walk steps on branch", "walk_clean": "clean walks",
              "walk_finest_is_part": "walk: finest = part", "walk_coarsest_is_object": "walk: coarsest = object"}


def compare_markdown(table: dict[str, Any]) -> str:
    """The comparison table as Markdown (mean ± std over seeds where there are several)."""
    headers = ["row", "paper's row", "object mIoU", "object acc", "part mIoU", "part acc", "overall mIoU",
               "overall acc", "test PSNR (dB)", "train (s)", "query (ms/view)", "field (MB)"]
    shown = [metric for metric in METRICS_3D + METRICS_WALKS if any(row.get(metric) for row in table["rows"])]
    headers += [EXTRA_HEADERS[metric] for metric in shown]
    lines = [f"# Comparison on `{table['scene']}`", "",
             f"Encoder: {table['encoder']}. Seeds (each draws the label noise, the auto-encoder and the field): "
             f"{table['seeds']}. IoU and accuracy in "
             "percent; 'field (MB)' is the size of the trained field's parameters and buffers. The 3D columns "
             "(fields with Gaussians, synthetic scenes) score the Gaussians' lifted features (every Gaussian, and "
             "those of opacity > 0.1) and their learned ones (`openhype.outputs.evaluation3d`). The walk columns "
             "(synthetic scenes) are the share of the labelled test pixels' geodesic steps that name the pixel's "
             "part or object, of clean part -> object walks, of walks whose finest step names the part and whose "
             "coarsest names the object (`openhype.outputs.walk_fidelity`).", "",
             _settings_line(table.get("settings") or {}), "",
             "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for row in table["rows"]:
        cells = [row["name"], row.get("paper", "")]
        for metric in METRICS + tuple(shown):
            value = row.get(metric)
            if value is None:
                cells.append("–")
            elif table["seeds"] > 1:
                cells.append(f"{value['mean']:.1f} ± {value['std']:.1f}")
            else:
                cells.append(f"{value['mean']:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
