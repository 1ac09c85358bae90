"""What several verbs share: resolving a run's config, opening a run, picking a field and a test view.

Convention: the config of a command is defaults < RUN/config.yaml < --config < --set < the verb's own
flags, checked completely before any work. Only the verbs that change what a run holds (preprocess,
train-ae, train, demo) write RUN/config.yaml, and only once they succeed; `--field` on eval, query,
render and export chooses which trained field to read and changes no setting. Imports stay inside the
functions: every verb's `add_arguments` runs for `openhype --help`, which must stay instant.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from openhype.core.errors import InputError

if TYPE_CHECKING:
    from openhype.core.config import Config
    from openhype.core.run_store import RunStore


def resolve_config(args: argparse.Namespace, store: RunStore | None = None,
                   extra_overrides: list[str] | None = None) -> Config:
    """Defaults < RUN/config.yaml (when it exists) < --config < --set < verb flags (`extra_overrides`)."""
    from openhype.core.config import Config
    from openhype.core.config_loader import config_from_dict, load_config, merge_mappings, to_dict

    base = None
    if store is not None:
        saved = store.saved_config()
        if saved is not None:
            base = merge_mappings(to_dict(Config()), saved)
            try:  # checked on its own first, so its errors name the file and not a flag
                config_from_dict(base)
            except InputError as error:
                raise InputError(f"{store.config_file}: {error}") from None
    overrides = list(getattr(args, "overrides", []) or []) + list(extra_overrides or [])
    return load_config(getattr(args, "config", None), overrides, base=base)


def open_run(args: argparse.Namespace, extra_overrides: list[str] | None = None) -> tuple[RunStore, Config]:
    """The run store of `args.run_dir` (which must exist) and the resolved config."""
    from openhype.core.run_store import RunStore

    store = RunStore(Path(args.run_dir)).require()
    return store, resolve_config(args, store, extra_overrides)


def chosen_kind(args: argparse.Namespace, config: Config) -> str:
    """The field kind a reading verb works on: --field, else the config's field.kind."""
    kind = getattr(args, "field", None) or config.field.kind
    config.field.of(kind)  # an unknown kind is bad input naming the registered ones
    return kind


def field_help(what: str) -> str:
    """Help text of a --field flag, naming the registered kinds."""
    from representations.registry import registered_fields

    return f"{what} ({' | '.join(registered_fields())}; default: config field.kind)"


def test_frame(store: RunStore, index: int):
    """Test frame `index` of the run's scene, or an InputError naming the valid range."""
    frames = store.scene().split("test")
    if not 0 <= index < len(frames):
        raise InputError(f"--view {index}: the scene has {len(frames)} test views (0..{len(frames) - 1})")
    return frames[index]
