"""The codebook of the Gaussian path against every distinct feature decoded: mIoU paired on the same runs.

Each RUN (a trained splat field) is evaluated on the Gaussian path (`openhype eval RUN --field splat --3d`)
once per codebook size (`query.codebook`; 0: every distinct feature decoded, the cache before the codebook),
the same auto-encoder and field for every size. Printed per run and size: object and part mIoU (rendered
and 3D), the walks' share on the branch, the decoded-cache size on disk and the seconds of the first eval
(which builds the cache); then each size's difference from size 0, mean and population std over the runs.
The evals write into the runs (eval/, cache/): give copies. Results go to OUT/codebook.json and .md.

Usage: python -m benchmarks.bench_codebook OUT RUN [RUN ...] [--sizes 0,4096,16384]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from benchmarks.common import cache_bytes, metrics_of, openhype
from openhype.core import atomic
from openhype.core.errors import InputError, run_script


def evaluated(run: Path, size: int) -> dict[str, float]:
    shutil.rmtree(run / "cache", ignore_errors=True)  # each size builds its own cache: the first eval's cost
    started = time.perf_counter()
    done = openhype("eval", str(run), "--field", "splat", "--3d", "--quiet", "--set", f"query.codebook={size}",
                    "--set", "query.path=gaussians")
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise InputError(f"{run}: eval with query.codebook={size} failed (exit {done.returncode}):\n"
                         f"{done.stdout[-3000:]}")
    results = json.loads((run / "eval" / "splat" / "results.json").read_text())
    return {**metrics_of(results), "cache_mb": cache_bytes(run) / 1e6, "seconds": seconds}


def report(record: dict, sizes: list[int]) -> str:
    keys = ["object", "part", "3d object", "3d part", "walks"]
    lines = ["| run | codebook | " + " | ".join(keys) + " | cache MB | eval s |",
             "|---|---|" + "---|" * (len(keys) + 2)]
    for run, by_size in record["runs"].items():
        for size in sizes:
            m = by_size[str(size)]
            lines.append(f"| {Path(run).parent.name}/{Path(run).name} | {size} | "
                         + " | ".join(f"{m[k]:.2f}" for k in keys) + f" | {m['cache_mb']:.0f} | {m['seconds']:.1f} |")
    lines += ["", "Paired against codebook 0 (mean ± population std over the runs):", ""]
    for size in sizes[1:]:
        parts = []
        for key in keys:
            differences = [by_size[str(size)][key] - by_size[str(sizes[0])][key] for by_size in record["runs"].values()]
            parts.append(f"{key} {np.mean(differences):+.2f} ± {np.std(differences):.2f}")
        lines.append(f"- codebook {size}: " + "; ".join(parts))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--sizes", default="0,4096,16384")
    args = parser.parse_args(argv)
    sizes = [int(size) for size in args.sizes.split(",")]
    if sizes[0] != 0:
        raise InputError("--sizes: start with 0 (every distinct feature), the reference of the pairs")
    args.out.mkdir(parents=True, exist_ok=True)
    record_file = args.out / "codebook.json"
    record = json.loads(record_file.read_text()) if record_file.exists() else {"runs": {}}
    for run in args.runs:
        by_size = record["runs"].setdefault(str(run), {})
        for size in sizes:
            if str(size) not in by_size:
                by_size[str(size)] = evaluated(run, size)
                print(f"bench_codebook: {run} codebook {size}: {by_size[str(size)]}", flush=True)
                atomic.write_json(record_file, record)
    text = report(record, sizes)
    atomic.write_text(args.out / "codebook.md", text + "\n")
    print(text)


if __name__ == "__main__":
    run_script(main)
