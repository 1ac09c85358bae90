"""A sweep's plan: the run directories, the units of work in each, and the chains they run in.

Convention: settings whose preprocessing and auto-encoder settings are the same (what those stages'
stamps cover: `preprocess.relevant_settings`, `autoencoder_training.autoencoder_settings`) share one run
directory per scene and seed: OUT/SCENE/seed-S when those settings are the base config's, else
OUT/SCENE/SLUG/seed-S, SLUG naming the swept preprocess and autoencoder values of the directory's first
setting (`grid.slug`, e.g. `autoencoder.latent_dim=16`). Seed S draws every source of randomness
(`compare.seed_config_of`). In a run directory each (setting, field kind) is one `compare.Unit`,
recorded as compare/sweep-KIND-SLUG.json (SLUG of all its swept values) and trained into field/KIND,
or into field/KIND-SLUG when its swept field or train values are not the base config's: settings that
differ only in query keys evaluate one trained field. A run directory's work is one `Chain`: its
shared stages first, then its units in grid order, one after another (the run store's lock admits one
writer, and every unit needs the shared stages); different chains share nothing.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from openhype.core.config import Config
from openhype.core.config_loader import to_dict
from openhype.stages.autoencoder_training import autoencoder_settings
from openhype.stages.preprocess import relevant_settings
from openhype.studies.compare import Unit, seed_config_of
from openhype.studies.sweep.grid import Setting
from openhype.studies.sweep.tasks import Task

UPSTREAM = ("preprocess", "autoencoder")  # the sections a run directory is made under
TRAINING = ("field", "train")  # the sections a trained field is made under


@dataclasses.dataclass(frozen=True)
class Chain:
    """The steps of one run directory, in the order they run."""

    run: Path
    tasks: tuple[Task, ...]

    @property
    def units(self) -> tuple[Task, ...]:
        return tuple(task for task in self.tasks if task.unit is not None)


def upstream_key(config: Config) -> str:
    """What a run directory's shared stages are made under (without the seed, which has its folder)."""
    preprocess = {k: v for k, v in relevant_settings(config.preprocess).items() if k != "label_noise_seed"}
    return json.dumps({"preprocess": preprocess, "autoencoder": autoencoder_settings(config)},
                      sort_keys=True, default=str)


def _value(mapping: dict, key: str) -> Any:
    for part in key.split("."):
        mapping = mapping[part]
    return mapping


def field_variant(setting: Setting, base: Config) -> str | None:
    """The variant of the setting's trained fields (field/KIND-VARIANT): its swept field and train values
    that differ from the base config's, or None (field/KIND)."""
    mine, theirs = to_dict(setting.config), to_dict(base)
    differing = tuple((key, value) for key, value in setting.values
                      if key.split(".")[0] in TRAINING and _value(mine, key) != _value(theirs, key))
    return Setting(differing, setting.config).slug() if differing else None


def plan_sweep(scenes: list[tuple[str, Path]], settings: list[Setting], base: Config, fields: list[str],
               seeds: int, out: Path) -> list[Chain]:
    """The chains of a sweep: per scene (name, folder), run-directory group and seed (in that order)."""
    groups: dict[str, list[Setting]] = {}
    for setting in settings:
        groups.setdefault(upstream_key(setting.config), []).append(setting)
    folders: dict[str, str] = {}
    for key, members in groups.items():
        name = "" if key == upstream_key(base) else (members[0].slug(UPSTREAM) or "upstream")
        while name and name in folders.values():  # two groups whose names sanitise alike
            name += "-"
        folders[key] = name
    chains = []
    for scene_name, scene in scenes:
        for key, members in groups.items():
            for seed in range(seeds):
                run = out / scene_name / folders[key] / f"seed-{seed}" if folders[key] else \
                    out / scene_name / f"seed-{seed}"
                prepare = Task(scene, run, seed_config_of(members[0].config, seed), None, scene_name, seed)
                units = [Task(scene, run, config, Unit(f"sweep-{kind}-{setting.slug()}", config,
                                                       (config.query.aggregation,), kind,
                                                       field_variant(setting, base), kind),
                              scene_name, seed, setting.name)
                         for setting in members for config in [seed_config_of(setting.config, seed)]
                         for kind in fields]
                chains.append(Chain(run, (prepare, *units)))
    return chains
