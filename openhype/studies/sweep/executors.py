"""Executors of a sweep's chains: in this process, one step after another (`local`), or on Ray (`ray`).

Convention: `open_executor` checks and connects before any work (Ray missing, an address nobody answers
at: `InputError`), and is a context manager; the executor's `run(chains, progress)` runs every step of
every chain with `tasks.run_task`, tells `progress` of each finished one, and returns the results,
`results[c][t]` for step t of chain c. In a chain, step t + 1 starts after step t has finished (on Ray
it takes step t's result as an argument, so Ray schedules it only then), so no two steps write one run
directory at once and no unit starts before its shared stages; chains run side by side on Ray, one CPU
per step (Ray itself: `openhype.core.ray_session`). The first failing step stops the sweep; the others are
cancelled, finished units stay recorded.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

from openhype.core.errors import InputError
from openhype.core.ray_session import EXECUTORS, finished, ray_session
from openhype.studies.sweep.plan import Chain
from openhype.studies.sweep.progress import SweepProgress
from openhype.studies.sweep.tasks import TaskResult, run_task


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
        for ref, result in finished(ray, list(where), lambda ref: chains[where[ref][0]].tasks[where[ref][1]].what):
            c, t = where[ref]
            results[c][t] = result
            progress.finished(c, t, result)
        return results  # type: ignore[return-value]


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
    with ray_session(ray_address, workers) as (ray, cpus):
        yield RayExecutor(ray, cpus)
