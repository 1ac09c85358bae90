"""Atomic writes, the project's only way to write a file: a temporary sibling first, then `os.replace`,
so a crash leaves no half file and the previous version stays until the new one is complete.

Convention: temporary names are unique (`mkstemp`), hidden and marked (`.NAME.partial-XXXX`) and live in
the target's folder (so the rename never crosses file systems); what a killed process leaves of them is
found by that mark (`remove_partials`, run by the run store under its lock). Finished files get the permissions a plain `open`
would give (0666 minus the umask; folders 0777 minus the umask), not mkstemp's private 0600.
`atomic_dir(path)` does the same for a whole output directory: the caller fills a temporary sibling
directory, which replaces `path` only when the block finishes without an exception.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


PARTIAL = ".partial-"  # in the name of every temporary


def remove_partials(root: str | Path) -> list[Path]:
    """Delete the temporaries a killed writer left below `root` (only this module's, by their mark);
    returns what was removed. Call it only while no other writer can be working there."""
    removed = []
    for path in sorted(Path(root).rglob(f".*{PARTIAL}*"), key=lambda p: len(p.parts), reverse=True):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
        removed.append(path)
    return removed


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary file path beside `path`; it is renamed to `path` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}{PARTIAL}", suffix=path.suffix, dir=path.parent)
    os.close(handle)
    temporary_path = Path(temporary)
    try:
        yield temporary_path
        os.chmod(temporary_path, 0o666 & ~_umask())
        os.replace(temporary_path, path)
    finally:
        temporary_path.unlink(missing_ok=True)


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as temporary:
        temporary.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode())


def write_json(path: str | Path, value: Any) -> None:
    write_text(path, json.dumps(value, indent=2) + "\n")


def save_torch(path: str | Path, value: Any) -> None:
    """`torch.save(value)` to `path`, atomically."""
    import torch

    with atomic_path(path) as temporary:
        torch.save(value, temporary)


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield an empty temporary directory beside `path`; it replaces `path` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = Path(tempfile.mkdtemp(prefix=f".{path.name}{PARTIAL}", dir=path.parent))
    try:
        yield temporary
        os.chmod(temporary, 0o777 & ~_umask())
        previous = None
        if path.exists():  # moved aside (two renames), so the old outputs are never half-deleted
            previous = Path(tempfile.mkdtemp(prefix=f".{path.name}{PARTIAL}old-", dir=path.parent))
            os.replace(path, previous / path.name)
        os.replace(temporary, path)
        if previous is not None:
            shutil.rmtree(previous)
    finally:
        if temporary.exists():
            shutil.rmtree(temporary)
