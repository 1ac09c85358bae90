"""The capture axis of the scale benchmark: hundreds of views of ~1000 px, each stage's seconds and peak memory.

A capture VxWxH is the synthetic room (`openhype synth`, seed 0: the room every splat of the benchmark shows) seen
by V train views (and `--test-views` test views) of W x H pixels. Per capture, each command runs alone in its
own process, timed by `/usr/bin/time -f "%e %M"` (seconds, peak RSS) and, with `--memory-gb G`, capped in a
cgroup-v1 memory group of G GiB (`benchmarks.common.capped`):
- synth (the scene; not a stage of a user's run), preprocess, train-ae: once per capture (OUT/VxWxH/run);
- import: `openhype train COPY --from FILE` for each splat file of `--splats` in a copy of that run
  (OUT/VxWxH/NAME): a splat trained elsewhere given the hierarchy without training, i.e. the consensus (the
  views' masks matched through its depth) and the lift onto its Gaussians, whose own seconds and matches
  the run's train.json records;
- eval: `openhype eval COPY --field splat` (with `--eval`, for every splat file; the test views' size is the
  capture's).
- train: `openhype train COPY --field splat` (with `--train`) in a copy of the run (OUT/VxWxH/trained): the splat
  trained on the capture under the default schedule, its seconds per step at each render size from train.json.
The record goes to OUT/capture.json (a command already measured is kept: a run may go on another session) and
the table, with the growth of each figure between captures (per view and per pixel), to OUT/capture.md.

Usage: python -m benchmarks.bench_capture OUT --splats FILE[,FILE...] [--captures 48x192x144,200x960x720]
       [--test-views 12] [--eval] [--train] [--memory-gb 8]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from benchmarks.common import cpu_name, fresh_copy, measured_command
from openhype.core import atomic
from openhype.core.errors import InputError, run_script

STAGES = ("synth", "preprocess", "train-ae")
SPLAT_STAGES = ("import", "eval")


def parse_capture(text: str) -> tuple[int, int, int]:
    try:
        views, width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--captures: {text!r} is not VIEWSxWIDTHxHEIGHT") from None
    if min(views, width, height) < 1:
        raise InputError(f"--captures: {text!r} has a count below 1")
    return views, width, height


def stage_command(stage: str, folder: Path, views: int, width: int, height: int, test_views: int) -> list[str]:
    cli = [sys.executable, "-m", "openhype.cli"]
    scene, run = folder / "scene", folder / "run"
    return {"synth": [*cli, "synth", str(scene), "--train-views", str(views), "--test-views", str(test_views),
                      "--width", str(width), "--height", str(height), "--quiet"],
            "preprocess": [*cli, "preprocess", str(scene), str(run), "--quiet"],
            "train-ae": [*cli, "train-ae", str(run), "--quiet"]}[stage]


def splat_command(stage: str, copy: Path, splat: Path) -> list[str]:
    cli = [sys.executable, "-m", "openhype.cli"]
    return {"import": [*cli, "train", str(copy), "--from", str(splat), "--quiet"],
            "eval": [*cli, "eval", str(copy), "--field", "splat", "--quiet"]}[stage]


def imported_info(copy: Path) -> dict:
    """What the import's train.json says of the consensus and the lift."""
    try:
        info = json.loads((copy / "field" / "splat" / "train.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    found, lift = info.get("consensus_found") or {}, info.get("lift") or {}
    return {"gaussians": (info.get("imported") or {}).get("gaussians"), "consensus_s": found.get("seconds"),
            "matches": found.get("matches"), "lift_s": lift.get("seconds")}


def trained_info(copy: Path) -> dict:
    """What a trained field's train.json says of its schedule: steps, Gaussians, seconds per render size."""
    try:
        info = json.loads((copy / "field" / "splat" / "train.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return {"steps": info.get("steps"), "gaussians": info.get("gaussians"), "train_s": info.get("train_s"),
            "steps_at": info.get("steps_at") or {}, "lift_s": (info.get("lift") or {}).get("seconds"),
            "consensus_s": (info.get("consensus_found") or {}).get("seconds")}


def training_table(record: dict) -> str:
    """The training rows: the command's seconds and peak, the loop's seconds per step at each render size."""
    rows = ["| capture | train | steps | Gaussians at the end | seconds per step, by render size | consensus | lift |",
            "|---|---|---|---|---|---|---|"]
    for key in sorted(record["captures"], key=parse_capture):
        entry = record["captures"][key]
        if "train" not in entry:
            continue
        info = entry.get("train_info", {})
        sizes = sorted(info.get("steps_at", {}).items(), key=lambda item: int(item[0].split("x")[0]))
        per_step = "; ".join(f"{size}: {at['seconds'] / at['steps']:.2f} s ({at['steps']} steps)"
                             for size, at in sizes if at["steps"])
        consensus, lift = (f"{info[name]:.1f} s" if info.get(name) else "" for name in ("consensus_s", "lift_s"))
        gaussians = f"{info['gaussians']:,}" if info.get("gaussians") else ""
        rows.append(f"| {key} | {_cell(entry['train'])} | {info.get('steps') or ''} | {gaussians} | {per_step} | "
                    f"{consensus} | {lift} |")
    return "\n".join(rows) if len(rows) > 2 else ""


def _cell(entry: dict | None) -> str:
    if entry is None:
        return ""
    if entry["exit"] != 0 or entry["seconds"] is None:
        return f"exit {entry['exit']}" + (f", {entry['peak_gib']:.1f} GiB" if entry["peak_gib"] else "")
    return f"{entry['seconds']:.1f} s, {entry['peak_gib']:.2f} GiB"


def table(record: dict) -> str:
    captures = sorted(record["captures"], key=lambda key: parse_capture(key))
    rows = ["| capture | splat | " + " | ".join(STAGES) + " | import | consensus | lift | eval |",
            "|---|---|" + "---|" * (len(STAGES) + 4)]
    for key in captures:
        entry = record["captures"][key]
        for name, splat in sorted(entry.get("splats", {}).items()) or [("", {})]:
            info = splat.get("info", {})
            gaussians = f"{name} ({info['gaussians']:,} Gaussians)" if info.get("gaussians") else name
            consensus = f"{info['consensus_s']:.1f} s ({info['matches']:,} matches)" if info.get("consensus_s") else ""
            lift = f"{info['lift_s']:.1f} s" if info.get("lift_s") else ""
            rows.append(f"| {key} | {gaussians} | " + " | ".join(_cell(entry.get(stage)) for stage in STAGES) +
                        f" | {_cell(splat.get('import'))} | {consensus} | {lift} | {_cell(splat.get('eval'))} |")
    growth = []
    for small in captures:  # along one axis at a time: more views at the same size, more pixels at the same views
        for large in captures:
            (v0, w0, h0), (v1, w1, h1) = parse_capture(small), parse_capture(large)
            if not ((v1 > v0 and (w1, h1) == (w0, h0)) or (v1 == v0 and w1 * h1 > w0 * h0)):
                continue
            parts = []
            for stage in ("preprocess", "train-ae"):
                a, b = record["captures"][small].get(stage), record["captures"][large].get(stage)
                if a and b and a["exit"] == b["exit"] == 0 and a["seconds"] and b["seconds"]:
                    parts.append(f"{stage} {b['seconds'] / a['seconds']:.1f}x time, "
                                 f"{b['peak_gib'] / a['peak_gib']:.2f}x memory")
            for name, splat in record["captures"][large].get("splats", {}).items():
                other = record["captures"][small].get("splats", {}).get(name, {})
                for stage in ("consensus_s", "lift_s"):
                    a, b = other.get("info", {}).get(stage), splat.get("info", {}).get(stage)
                    if a and b:
                        parts.append(f"{stage[:-2]} {b / a:.1f}x time")
                for stage in ("import", "eval"):
                    a, b = other.get(stage), splat.get(stage)
                    if a and b and a["exit"] == b["exit"] == 0 and a["seconds"] and b["seconds"]:
                        parts.append(f"{stage} {b['seconds'] / a['seconds']:.1f}x time, "
                                     f"{b['peak_gib'] / a['peak_gib']:.2f}x memory")
            axis = f"{v1 / v0:.1f}x views" if v1 > v0 else f"{w1 * h1 / (w0 * h0):.0f}x pixels a view"
            growth.append(f"- {small} -> {large} ({axis}): " + "; ".join(parts))
    return "\n".join(rows + ["", *growth])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--splats", default="", help="comma-separated splat files (3DGS PLY, .splat, ...) to import")
    parser.add_argument("--captures", default="48x192x144,200x960x720")
    parser.add_argument("--test-views", type=int, default=12)
    parser.add_argument("--eval", action="store_true", help="also run eval on every imported splat")
    parser.add_argument("--train", action="store_true", help="also train a splat on every capture (default schedule)")
    parser.add_argument("--memory-gb", type=float, default=None)
    args = parser.parse_args(argv)
    splats = [Path(path) for path in args.splats.split(",") if path]
    missing = [str(path) for path in splats if not path.is_file()]
    if missing:
        raise InputError(f"--splats: no such file {', '.join(missing)}")
    captures = [parse_capture(text) for text in args.captures.split(",") if text]
    args.out.mkdir(parents=True, exist_ok=True)
    record_file = args.out / "capture.json"
    record = json.loads(record_file.read_text()) if record_file.exists() else {"captures": {}}
    record.update({"cpu": cpu_name(), "threads": os.environ.get("OMP_NUM_THREADS"), "memory_gb": args.memory_gb,
                   "test_views": args.test_views})

    def measure(entry: dict, stage: str, command: list[str]) -> None:
        if (entry.get(stage) or {}).get("exit") == 0:
            return  # measured before
        entry[stage] = measured_command(command, args.memory_gb)
        got = entry[stage]
        print(f"  {stage}: exit {got['exit']}, {got['seconds']} s, peak {got['peak_gib']} GiB", flush=True)
        if got["exit"] != 0:
            print(got["tail"], file=sys.stderr)
        atomic.write_json(record_file, record)

    for views, width, height in captures:
        key = f"{views}x{width}x{height}"
        folder = args.out / key
        print(f"bench_capture: {views} views of {width}x{height} in {folder}", flush=True)
        entry = record["captures"].setdefault(key, {})
        for stage in STAGES:
            measure(entry, stage, stage_command(stage, folder, views, width, height, args.test_views))
        if args.train:
            trained = fresh_copy(folder / "run", folder / "trained")
            measure(entry, "train", [sys.executable, "-m", "openhype.cli", "train", str(trained), "--field", "splat",
                                     "--quiet"])
            entry["train_info"] = trained_info(trained)
            atomic.write_json(record_file, record)
        for splat in splats:
            copy = fresh_copy(folder / "run", folder / splat.stem)
            splat_entry = entry.setdefault("splats", {}).setdefault(splat.stem, {})
            measure(splat_entry, "import", splat_command("import", copy, splat))
            splat_entry["info"] = imported_info(copy)
            if args.eval:
                measure(splat_entry, "eval", splat_command("eval", copy, splat))
            atomic.write_json(record_file, record)
    header = f"CPU: {record['cpu']}; torch threads: {record['threads'] or 'default'}; test views {args.test_views}\n\n"
    text = header + table(record) + "\n" + (f"\n{training}\n" if (training := training_table(record)) else "")
    atomic.write_text(args.out / "capture.md", text)
    print(text)


if __name__ == "__main__":
    run_script(main)
