"""The query side at real size: splats of ~250k, 1M and 3M Gaussians over the synthetic room, each command's
seconds and peak memory.

A size S is RUN's splat with each Gaussian replicated k = ceil(S / N) times (the first S kept): the copies are
drawn inside the Gaussian's own ellipsoid (offsets of a third of its scales, turned by its rotation), each
with the opacity that makes k of them as opaque as the one (1 - (1 - a)^(1/k)), and its lifted feature
jittered by `JITTER` so that copies do not share one decode. It is saved into a copy of RUN through the run
store (`RunStore.save_field`), so every verb reads it as a trained field; the synthetic ground truth is the
room's, as for RUN. Per size, each command runs alone in its own process:
- eval: `openhype eval COPY --field splat` (the Gaussian path; builds the decoded cache);
- query: `openhype query COPY "red chair" --view 0` (one view, from the cache);
- prompt: `openhype query COPY "PROMPT" --gaussians OUT.ply` (a new prompt scored on every Gaussian);
- export: `openhype export COPY OUT.ply`; segment: `openhype segment COPY`;
- view: `openhype view COPY --port 0` until it prints its address (then stopped).
With `--keep-opacity` the copies keep their Gaussian's opacity (OUT/gaussians-SIZE-opaque): denser, but
segment and the 3D metric, which count opacities above 0.1, then count nearly every copy; with `--fine` they
are smaller Gaussians that fill their Gaussian (OUT/gaussians-SIZE-fine: scales / k^(1/3), opacity kept), as a
splat trained to millions is made of small Gaussians (a pixel blends a few times more of them, not k times more:
what the capture benchmark, `benchmarks.bench_capture`, lifts over hundreds of views). Seconds and peak
RSS come from `/usr/bin/time -f "%e %M"`; with `--memory-gb G` each command runs in a
cgroup-v1 memory group of G GiB (`/sys/fs/cgroup/memory`, as root), so a command that needs more is killed
(exit 137) where a laptop's would be. The table goes to OUT/scale.md and OUT/scale.json, with the growth of
each figure between sizes; a size's copy already built is kept, and the cache size on disk is reported.

Usage: python -m benchmarks.bench_scale RUN OUT [--sizes 250000,1000000,3000000] [--memory-gb 16]
       [--commands eval,query,prompt,export,segment,view] [--keep-opacity | --fine]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

from benchmarks.common import cache_bytes, cpu_name, fresh_copy, measured_command
from openhype.core import atomic
from openhype.core.errors import InputError, run_script

JITTER = 2e-3  # per coordinate of a copy's lifted feature (tangent units)
SEED = 0
COMMANDS = ("eval", "query", "prompt", "export", "segment", "view")
NEW_PROMPT = "a wooden leg under the seat"


def replicated_run(run: Path, target: Path, size: int, keep_opacity: bool = False, fine: bool = False) -> int:
    """A copy of `run` at `target` whose splat holds `size` Gaussians (module docstring); the count.
    `keep_opacity`: every copy keeps its Gaussian's opacity (denser than the original, but every copy of an
    opaque Gaussian is counted by segment and the 3D metric, which leave out opacities of 0.1 and below).
    `fine`: the copies are k smaller Gaussians (scales / k^(1/3), opacity kept) that fill their Gaussian's
    ellipsoid, as a splat trained to millions of Gaussians is made of small ones: each pixel blends a few
    times more of them than of the original's, not k times more."""
    import torch

    from openhype.core.run_store import RunStore, stamp_key
    from openhype.stages.lifting import seen
    from representations.splat.field import SplatField
    from representations.splat.projection import quaternion_to_rotation

    if (target / "field" / "splat").exists():
        return size
    partial = target.with_name(target.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    fresh_copy(run, partial)  # the run without its field; the grown field is saved into it before it is renamed
    source = RunStore(run)
    field = source.load_field("splat")
    lifted = field.lifted_features()
    if lifted is None:
        raise InputError(f"{run}: its splat has no lifted features (train it with this version)")
    copies = math.ceil(size / field.num_gaussians)
    keep = torch.arange(size) // copies  # the Gaussian each copy comes from
    g = {name: value.detach() for name, value in field.gaussians.items()}
    generator = torch.Generator().manual_seed(SEED)
    offsets = torch.randn(size, 3, generator=generator) * torch.exp(g["log_scales"][keep]) / 3.0
    rotation = quaternion_to_rotation(torch.nn.functional.normalize(g["quats"][keep], dim=-1))
    opacity = torch.sigmoid(g["opacity_logits"][keep])
    log_scales = g["log_scales"][keep] - (math.log(copies) / 3.0 if fine else 0.0)
    if not (keep_opacity or fine):
        opacity = (1.0 - (1.0 - opacity).clamp_min(1e-6) ** (1.0 / copies)).clamp(1e-6, 1 - 1e-6)
    features, weight = lifted
    jitter = torch.randn(size, features.shape[1], generator=generator) * JITTER
    lifted_to = seen(features)[keep][:, None]  # copies of Gaussians no view saw stay at the origin
    from representations.splat.gaussians import Gaussians

    big = Gaussians(means=g["means"][keep] + torch.einsum("nij,nj->ni", rotation, offsets), quats=g["quats"][keep],
                    log_scales=log_scales, opacity_logits=torch.logit(opacity), sh0=g["sh0"][keep],
                    shN=g["shN"][keep], features=g["features"][keep])
    grown = SplatField(field.config, big, field.scene_scale)
    grown.set_lifted_features(torch.where(lifted_to, features[keep] + jitter, features[keep]), weight[keep],
                              None if field.lifted_visibility() is None else field.lifted_visibility()[keep])
    if not field.has_learned_features():
        grown.mark_features_untrained()
    store = RunStore(partial)
    summary = {**source.train_info("splat"), "replicated": {"from": str(run), "copies": copies, "jitter": JITTER}}
    from openhype.core.config_loader import to_dict

    stamp = source.field_stamp("splat")
    store.save_field("splat", "splat", to_dict(field.config), grown, summary,
                     stamp_key({"replicated": size, "copies": copies}, {"field": stamp.digest}), stamp.inputs)
    partial.rename(target)
    return size


def command_line(name: str, run: Path, out: Path) -> list[str]:
    cli = [sys.executable, "-m", "openhype.cli"]
    return {"eval": [*cli, "eval", str(run), "--field", "splat", "--quiet"],
            "query": [*cli, "query", str(run), "red chair", "--view", "0", "--field", "splat",
                      "--out", str(out / "query.png")],
            "prompt": [*cli, "query", str(run), NEW_PROMPT, "--field", "splat", "--gaussians",
                       str(out / "prompt.ply")],
            "export": [*cli, "export", str(run), str(out / "export.ply"), "--field", "splat"],
            "segment": [*cli, "segment", str(run), "--field", "splat"],
            "view": [*cli, "view", str(run), "--port", "0", "--field", "splat"]}[name]


def measured(name: str, run: Path, out: Path, memory_gb: float | None) -> dict:
    """Seconds, peak RSS (GiB) and exit code of one command (the viewer: until it serves)."""
    return measured_command(command_line(name, run, out), memory_gb, serves=name == "view")


def table(record: dict) -> str:
    sizes = sorted(record["sizes"], key=int)
    rows = ["| Gaussians | " + " | ".join(record["commands"]) + " | RUN/cache |",
            "|---|" + "---|" * (len(record["commands"]) + 1)]
    for size in sizes:
        cells = []
        for name in record["commands"]:
            entry = record["sizes"][size].get(name)
            if entry is None:
                cells.append("")
            elif entry["exit"] != 0 or entry["seconds"] is None:
                cells.append(f"exit {entry['exit']}" + (f", {entry['peak_gib']:.1f} GiB" if entry["peak_gib"] else ""))
            else:
                cells.append(f"{entry['seconds']:.1f} s, {entry['peak_gib']:.2f} GiB")
        cache = record["sizes"][size].get("cache_bytes", 0) / 1e9
        rows.append(f"| {int(size):,} | " + " | ".join(cells) + f" | {cache:.2f} GB |")
    growth = []
    for small, large in zip(sizes, sizes[1:]):
        ratio = int(large) / int(small)
        parts = []
        for name in record["commands"]:
            a, b = record["sizes"][small].get(name), record["sizes"][large].get(name)
            if a and b and a["exit"] == 0 and b["exit"] == 0 and a["seconds"] and b["seconds"]:
                parts.append(f"{name} {b['seconds'] / a['seconds']:.2f}x time, "
                             f"{b['peak_gib'] / a['peak_gib']:.2f}x memory")
        growth.append(f"- {int(small):,} -> {int(large):,} ({ratio:.1f}x Gaussians): " + "; ".join(parts))
    return "\n".join(rows + ["", *growth])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--sizes", default="250000,1000000,3000000")
    parser.add_argument("--memory-gb", type=float, default=None)
    parser.add_argument("--commands", default=",".join(COMMANDS))
    parser.add_argument("--keep-opacity", action="store_true",
                        help="copies keep their Gaussian's opacity (so segment and the 3D metric count them all)")
    parser.add_argument("--fine", action="store_true",
                        help="copies are smaller Gaussians filling their Gaussian (scales / k^(1/3), opacity kept)")
    args = parser.parse_args(argv)
    sizes = [int(size) for size in args.sizes.split(",")]
    commands = [name for name in args.commands.split(",") if name]
    unknown = [name for name in commands if name not in COMMANDS]
    if unknown:
        raise InputError(f"--commands: unknown {', '.join(unknown)} (choose {', '.join(COMMANDS)})")
    args.out.mkdir(parents=True, exist_ok=True)
    record_file = args.out / "scale.json"
    record = json.loads(record_file.read_text()) if record_file.exists() else {"sizes": {}}
    record.update({"run": str(args.run), "commands": commands, "memory_gb": args.memory_gb,
                   "cpu": cpu_name(), "threads": os.environ.get("OMP_NUM_THREADS")})
    for size in sizes:
        copy = args.out / f"gaussians-{size}{'-opaque' if args.keep_opacity else ''}{'-fine' if args.fine else ''}"
        started = time.perf_counter()
        replicated_run(args.run, copy, size, args.keep_opacity, args.fine)
        print(f"bench_scale: {size:,} Gaussians in {copy} ({time.perf_counter() - started:.0f} s)", flush=True)
        entry = record["sizes"].setdefault(str(size), {})
        for name in commands:
            entry[name] = measured(name, copy, copy, args.memory_gb)
            got = entry[name]
            print(f"  {name}: exit {got['exit']}, {got['seconds']} s, peak {got['peak_gib']} GiB", flush=True)
            if name == "eval":
                entry["cache_bytes"] = cache_bytes(copy)
            atomic.write_json(record_file, record)
    atomic.write_text(args.out / "scale.md", table(record) + "\n")
    print(table(record))


if __name__ == "__main__":
    run_script(main)
