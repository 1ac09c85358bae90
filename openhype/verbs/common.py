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
