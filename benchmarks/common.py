"""What the benchmark scripts share: the CLI as a subprocess, a run copied without its field, a run's figures,
a command timed (and capped) in its own process, the CPU's name and its kernels.

Convention: a benchmark runs each `openhype` command in its own process (`openhype`, `measured_command`), so
what it measures is what a user's command costs; no bench_* script imports another, they import this module
(and `benchmarks.probes`, what benchmarks and tests share). Times are seconds, memory GiB.
"""

from __future__ import annotations

import os
import platform
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

# torch, MKL and oneDNN held to AVX2 kernels (unset: the CPU's own, AVX-512 where it has them)
AVX2_KERNELS = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
# what `fresh_copy` leaves out of a run: its field and everything made from it
LEFT_OUT = ("field", "eval", "cache", "compare", "pictures", "segments", ".lock")
CGROUP = Path("/sys/fs/cgroup/memory/openhype-bench")


def openhype(*args: str) -> subprocess.CompletedProcess:
    """`openhype ARGS` in its own process; stdout and stderr together in `.stdout`."""
    return subprocess.run([sys.executable, "-m", "openhype.cli", *args], stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)


def fresh_copy(run: Path, target: Path) -> Path:
    """A copy of `run` without its field and what was made from it (the scene, preprocess and auto-encoder kept);
    a `target` already there is kept."""
    if not target.exists():
        partial = target.with_name(target.name + ".partial")
        shutil.rmtree(partial, ignore_errors=True)
        shutil.copytree(run, partial, ignore=lambda folder, names: [n for n in names if n in LEFT_OUT]
                        if Path(folder) == run else [])
        partial.rename(target)
    return target


def metrics_of(results: dict) -> dict[str, float]:
    """Object / part mIoU rendered and in 3D, the walks' steps on the branch and the test PSNR, from an
    `openhype eval` (or `demo`) results.json; nan for what the eval did not score."""
    summary, three_d = results["summary"], results.get("3d", {}).get("summary", {})
    return {"object": summary["object"]["miou"], "part": summary["part"]["miou"],
            "3d object": three_d.get("object", {}).get("miou", float("nan")),
            "3d part": three_d.get("part", {}).get("miou", float("nan")),
            "walks": results.get("walks", {}).get("steps_on_branch", float("nan")), "psnr": results["psnr"]}


def cache_bytes(run: Path) -> int:
    """Bytes of RUN/cache on disk."""
    return sum(f.stat().st_size for f in (run / "cache").rglob("*") if f.is_file()) if (run / "cache").exists() else 0


def capped(command: list[str], memory_gb: float | None) -> list[str]:
    """`command` under /usr/bin/time, in a cgroup-v1 memory group of `memory_gb` GiB when a cap is asked
    (`CGROUP`, as root): a command that needs more is killed (exit 137)."""
    timed = ["/usr/bin/time", "-f", "TIME %e %M", *command]
    if memory_gb is None:
        return timed
    CGROUP.mkdir(exist_ok=True)
    (CGROUP / "memory.limit_in_bytes").write_text(str(int(memory_gb * 2**30)))
    return ["sh", "-c", f'echo $$ > {CGROUP}/cgroup.procs && exec "$@"', "capped", *timed]


def measured_command(command: list[str], memory_gb: float | None, serves: bool = False) -> dict:
    """Seconds, peak RSS (GiB), exit code and output tail of `command` under /usr/bin/time (`capped`); a command
    that `serves` (the viewer) is timed until it prints its address, then stopped."""
    started = time.perf_counter()
    process = subprocess.Popen(capped(command, memory_gb), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True)
    lines, ready = [], None
    for line in process.stdout:
        lines.append(line)
        if serves and line.startswith("view: ") and " at http" in line:
            ready = time.perf_counter() - started
            # the viewer under /usr/bin/time (the process `sh` became): stop it, and time reports its peak
            for child in Path(f"/proc/{process.pid}/task/{process.pid}/children").read_text().split():
                os.kill(int(child), signal.SIGTERM)
    process.wait()
    timing = [line for line in lines if line.startswith("TIME ")]
    seconds, peak = (float(timing[-1].split()[1]), int(timing[-1].split()[2]) / 2**20) if timing else (None, None)
    code = process.returncode
    if serves:
        seconds, code = ready, (0 if ready is not None else process.returncode or 1)
    return {"seconds": seconds, "peak_gib": peak, "exit": code,
            "tail": "".join(line for line in lines if not line.startswith("TIME "))[-600:]}


def cpu_name() -> str:
    """The CPU's model name and the vector extensions that change torch's kernels."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.machine()
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")), "")
    flags = next((line.split(":", 1)[1].split() for line in info.splitlines() if line.startswith("flags")), [])
    kept = [flag for flag in ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile") if flag in flags]
    return f"{model or platform.machine()} ({', '.join(kept) or 'no AVX2'})"
