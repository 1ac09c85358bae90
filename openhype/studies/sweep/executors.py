"""Executors of a sweep's chains: in this process, one step after another (`local`), or on Ray (`ray`).

Convention: `open_executor` checks and connects before any work (Ray missing, an address nobody answers
at: `InputError`), and is a context manager; the executor's `run(chains, progress)` runs every step of
every chain with `tasks.run_task`, tells `progress` of each finished one, and returns the results,
`results[c][t]` for step t of chain c. In a chain, step t + 1 starts after step t has finished (on Ray
it takes step t's result as an argument, so Ray schedules it only then), so no two steps write one run
directory at once and no unit starts before its shared stages; chains run side by side on Ray, one CPU
per step. The local Ray this command starts has `workers` CPUs (at most that many steps at once); on a
cluster (`--ray-address`) Ray's scheduler decides, openhype must be importable by its workers, and a
cluster with token authentication needs RAY_AUTH_MODE=token (and its token) here. The first failing
step stops the sweep; the others are cancelled, finished units stay recorded.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from openhype.core.errors import InputError
from openhype.studies.sweep.plan import Chain
from openhype.studies.sweep.progress import SweepProgress
from openhype.studies.sweep.tasks import TaskResult, run_task

EXECUTORS = ("local", "ray")


class LocalExecutor:
    """Every step in this process, chain after chain."""

    parallel = 1

    def run(self, chains: list[Chain], progress: SweepProgress) -> list[list[TaskResult]]:
        results = []
        for c, chain in enumerate(chains):
            results.append([])
            for t, task in enumerate(chain.tasks):
                results[-1].append(run_task(task))
                progress.finished(c, t, results[-1][-1])
        return results


class RayExecutor:
    """Every step a Ray task of one CPU, each chain's steps depending on each other in order."""

    def __init__(self, ray: Any, parallel: int):
        self.ray = ray
        self.parallel = parallel

    def run(self, chains: list[Chain], progress: SweepProgress) -> list[list[TaskResult]]:
        ray = self.ray
        remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        where: dict[Any, tuple[int, int]] = {}
        for c, chain in enumerate(chains):
            previous = None
            for t, task in enumerate(chain.tasks):
                previous = remote.remote(task, previous)
                where[previous] = (c, t)
        results: list[list[TaskResult | None]] = [[None] * len(chain.tasks) for chain in chains]
        pending = list(where)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                c, t = where[done[0]]
                try:
                    results[c][t] = ray.get(done[0])
                except ray.exceptions.RayError as error:  # a task's exception, or a worker lost
                    cause = getattr(error, "cause", None)
                    if isinstance(cause, InputError):
                        raise InputError(str(cause)) from None
                    raise RuntimeError(f"{chains[c].tasks[t].what} failed on Ray:\n{error}") from None
                progress.finished(c, t, results[c][t])
        finally:
            for ref in pending:  # after a failure or an interrupt: nothing else starts
                ray.cancel(ref, force=True)
        return results  # type: ignore[return-value]


def _check_reachable(address: str) -> None:
    """A HOST:PORT (or ray://HOST:PORT) address must accept a connection; 'auto' is left to Ray."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--ray-address {address}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=3).close()
    except OSError as error:
        raise InputError(f"--ray-address {address}: unreachable ({error.strerror or error})") from None


@contextlib.contextmanager
def _absolute_pythonpath() -> Iterator[None]:
    """PYTHONPATH with this package's folder first and every entry absolute while Ray starts, so the
    workers it starts (they inherit it) import the same openhype from any working directory."""
    import openhype

    before = os.environ.get("PYTHONPATH")
    entries = [str(Path(openhype.__file__).resolve().parents[1])]
    entries += [str(Path(entry).resolve()) for entry in (before or "").split(os.pathsep) if entry]
    os.environ["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(entries))
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = before


@contextlib.contextmanager
def open_executor(kind: str, ray_address: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """The executor `kind` (see the module docstring); a Ray this opens is shut down on leaving, one
    already running in this process (`ray.init` by the caller) is used as it is."""
    if kind not in EXECUTORS:
        raise InputError(f"--executor: unknown {kind!r} (choose from {', '.join(EXECUTORS)})")
    if kind == "local":
        if ray_address is not None:
            raise InputError("--ray-address: only with --executor ray")
        yield LocalExecutor()
        return
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise InputError(f"--workers: must be at least 1, got {workers}")
    try:
        import ray
    except ImportError:
        raise InputError("--executor ray: Ray is not installed (pip install 'openhype[ray]')") from None
    if ray.is_initialized():
        yield RayExecutor(ray, int(ray.cluster_resources().get("CPU", workers)))
        return
    if ray_address is not None:
        _check_reachable(ray_address)
    options = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    try:
        if ray_address is None:
            with _absolute_pythonpath():
                ray.init(num_cpus=workers, object_store_memory=200 * 1024 * 1024, **options)
        else:
            ray.init(address=ray_address, **options)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as error:
        # a cluster started with token authentication (Ray's default) refuses a client without its token
        hint = "; a cluster with token authentication needs RAY_AUTH_MODE=token here (and its token)" \
            if ray_address is not None and "RAY_AUTH_MODE" not in os.environ else ""
        raise InputError(f"--ray-address {ray_address or '(local)'}: Ray did not start or connect "
                         f"({' '.join(str(error).split())[:200]}){hint}") from None
    try:
        yield RayExecutor(ray, workers if ray_address is None else int(ray.cluster_resources().get("CPU", 1)))
    finally:
        ray.shutdown()
