"""What several verbs share: resolving a run's config."""

from __future__ import annotations

import argparse

import yaml

from openhype import atomic
from openhype.config import Config, dump_config, load_config, merge_mappings, to_dict
from openhype.errors import InputError
from openhype.run_dir import RunPaths


def resolve_config(args: argparse.Namespace, run: RunPaths | None = None,
                   extra_overrides: list[str] | None = None) -> Config:
    """Defaults < RUN/config.yaml (when it exists) < --config < --set < verb flags (`extra_overrides`)."""
    base = None
    if run is not None and run.config.exists():
        try:
            base = _merged_with_defaults(yaml.safe_load(run.config.read_text()) or {})
        except yaml.YAMLError as error:
            raise InputError(f"{run.config}: not valid YAML ({error})") from None
    overrides = list(getattr(args, "overrides", []) or []) + list(extra_overrides or [])
    return load_config(getattr(args, "config", None), overrides, base=base)


def _merged_with_defaults(saved: dict) -> dict:
    return merge_mappings(to_dict(Config()), saved)


def write_resolved_config(run: RunPaths, config: Config) -> None:
    atomic.write_text(run.config, dump_config(config))


def open_run(args: argparse.Namespace, extra_overrides: list[str] | None = None):
    """The `openhype.pipeline.Run` of `args.run_dir` with the resolved config. Verbs write the config
    back (`write_resolved_config`) only once they succeed, so a failure leaves the run as it was."""
    from pathlib import Path

    from openhype.pipeline import Run

    paths = RunPaths(Path(args.run_dir))
    if not paths.root.is_dir():
        raise InputError(f"{paths.root}: no such run directory")
    return Run(paths, resolve_config(args, paths, extra_overrides))


def test_frame(run, index: int):
    """Test frame `index` of the run's scene, or an InputError naming the valid range."""
    frames = run.scene.split("test")
    if not 0 <= index < len(frames):
        raise InputError(f"--view {index}: the scene has {len(frames)} test views (0..{len(frames) - 1})")
    return frames[index]
