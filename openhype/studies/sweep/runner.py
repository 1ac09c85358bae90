"""`run_sweep`: check everything, plan the run directories and units, run them, write the report.

Convention: every check comes before any work and before anything is written (the fields, the seeds,
the plan's size, every grid point's config, the scenes, where OUT lies and that it can be written, the
devices, the executor and its Ray address); a check that fails is an `InputError`. Work then goes
through the run directories' units (`openhype.studies.sweep.plan`), reused where recorded, so a killed sweep run
again does only what is missing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from openhype.core import atomic
from openhype.core.config import Config
from openhype.core.config_loader import to_dict
from openhype.core.data import load_scene
from openhype.core.device import resolve_device
from openhype.core.errors import InputError
from openhype.core.ray_session import check_workers
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation import native_views
from openhype.studies.sweep.executors import open_executor
from openhype.studies.sweep.grid import MAX_UNITS, Axis, Setting, sweep_grid
from openhype.studies.sweep.plan import plan_sweep
from openhype.studies.sweep.progress import SweepProgress
from openhype.studies.sweep.report import sweep_table, write_report
from representations.registry import registered_fields


def _scenes(paths: list[Path], out: Path) -> list[tuple[str, Path]]:
    """(name, folder) of each scene: it loads, has prompt annotations, its name is its own, and OUT is
    neither it nor inside it."""
    if not paths:
        raise InputError("SCENE: no scene given")
    scenes: list[tuple[str, Path]] = []
    for path in paths:
        scene = load_scene(path)
        native_views(scene)  # a sweep scores the scene's own annotations
        name = Path(scene.root).name
        if name in (known for known, _ in scenes):
            raise InputError(f"SCENE: two scenes are named {name!r} (their runs would share OUT/{name})")
        RunStore(out).check_writable_location(Path(scene.root))
        scenes.append((name, Path(scene.root)))
    return scenes


def run_sweep(scene_paths: list[Path], out: Path, base: Config, preset: str | None, grid: list[str],
              fields: list[str], seeds: int = 1, executor: str = "local", ray_address: str | None = None,
              workers: int | None = None, progress: bool = True, max_units: int = MAX_UNITS,
              planned: tuple[list[Axis], list[Setting]] | None = None) -> dict[str, Any]:
    """Run the sweep; write OUT/sweep.json, OUT/sweep.md and the plots; return the table. A plan of more
    than `max_units` units is refused before any grid point is built. `planned`: the (axes, settings) that
    `grid.sweep_grid` already built of these arguments (the verb checks them before torch loads)."""
    unknown = [kind for kind in fields if kind not in registered_fields()]
    if not fields or unknown:
        raise InputError(f"--fields: unknown {', '.join(unknown) or '(none given)'} "
                         f"(registered: {', '.join(registered_fields())})")
    if seeds < 1:
        raise InputError(f"--seeds: must be at least 1, got {seeds}")
    check_workers(workers)
    axes, settings = planned or sweep_grid(to_dict(base), preset, grid, len(scene_paths), seeds, len(fields),
                                           max_units)
    scenes = _scenes(scene_paths, out)
    atomic.check_writable(out)
    for setting in settings:
        resolve_device(setting.config.train.device, "train.device")
        resolve_device(setting.config.query.device, "query.device")
    with open_executor(executor, ray_address, workers) as runner:
        chains = plan_sweep(scenes, settings, base, fields, seeds, out)
        bar = SweepProgress(chains, runner.parallel, bar=progress)
        try:
            results = runner.run(chains, bar)
        finally:
            bar.close()
    encoder = RunStore(chains[0].run).mask_data(splits=()).encoder_name
    table = sweep_table(scenes, seeds, fields, preset, axes, settings, chains, results, out, encoder)
    write_report(table, out)
    return table
