"""One step of a sweep: a run directory's shared stages, or one unit of work in it.

Convention: a `Task` is plain data (paths, configs, a `compare.Unit`), so it travels to a Ray worker as
it is; `run_task` runs it in whatever process it is given, holding the run directory's lock for the
whole step and with torch on one thread (restored afterwards), so a unit gives the same numbers in this
process and on a Ray worker. Stages report no progress bars of their own (the sweep's bar counts units).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

from openhype.core.allocator import keep_freed_memory
from openhype.core.config import Config
from openhype.core.data import load_scene
from openhype.core.run_store import RunStore
from openhype.studies.compare import Unit, prepare_run, run_unit


@dataclasses.dataclass(frozen=True)
class Task:
    """The shared stages of run directory `run` (`unit` None: preprocess and auto-encoder under
    `config`) or one unit in it; `scene_name`, `seed` and `setting` (a `grid.Setting` name) say which."""

    scene: Path
    run: Path
    config: Config
    unit: Unit | None
    scene_name: str
    seed: int
    setting: str = ""

    @property
    def what(self) -> str:
        """How progress lines name it."""
        if self.unit is None:
            return f"the shared stages of {self.run}"
        return f"{self.scene_name} seed {self.seed} {self.unit.kind} [{self.setting}]"


@dataclasses.dataclass(frozen=True)
class TaskResult:
    """Rows of a unit (row label -> metrics; none for shared stages), whether nothing had to be computed
    (a recorded unit, reused stages), and the seconds the step took."""

    rows: dict[str, dict]
    reused: bool
    seconds: float


def run_task(task: Task, after: Any = None) -> TaskResult:
    """Run `task`. `after` is the result of the step before it in its chain: on Ray it makes this step
    wait for that one; it is not used."""
    import torch

    keep_freed_memory()  # a Ray worker is a process of its own
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the same thread count for every unit, whichever executor runs it
    started = time.perf_counter()
    try:
        store = RunStore(task.run)
        with store.lock("sweep"):
            if task.unit is None:
                reused = prepare_run(load_scene(task.scene), store, task.config, progress=False)
                return TaskResult({}, reused, time.perf_counter() - started)
            result = run_unit(store, task.unit, progress=False)
            return TaskResult(result.rows, result.recorded, time.perf_counter() - started)
    finally:
        torch.set_num_threads(threads)
