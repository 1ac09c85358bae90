"""Atomic writes, the project's only way to write a file: a temporary sibling first, then `os.replace`,
so a crash leaves no half file and the previous version stays until the new one is complete.

Convention: temporary names are unique (`mkstemp`), hidden and marked (`.NAME.partial-XXXX`) and live in
the target's folder (so the rename never crosses file systems); what a killed process leaves of them is
found by that mark (`remove_partials`, run by the run store under its lock). Finished files get the
permissions a plain `open` would give (0666 minus the umask; folders 0777 minus the umask), not mkstemp's private 0600.
`atomic_dir(path)` does the same for a whole output directory: the caller fills a temporary sibling
directory, which replaces `path` only when the block finishes without an exception (swapped in one step
where Linux allows it, `replace_dir`; a folder another writer finished there meanwhile is replaced alike).
`check_writable(path)` asks the file system up front, before a command's work, whether `path` could be
written at all (a read-only mount, a forbidden folder).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from openhype.core.errors import InputError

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


def remove_partials_of(path: str | Path) -> None:
    """Delete what a killed writer left of `path` (its marked temporaries beside it)."""
    path = Path(path)
    for partial in path.parent.glob(f".{path.name}{PARTIAL}*"):
        partial.unlink(missing_ok=True)


def check_writable(path: str | Path) -> None:
    """`InputError` naming `path` when it cannot be written: a probe file is made and removed in the nearest
    folder of `path` that exists (`path` itself when it is a folder). Instant; it finds read-only file
    systems and forbidden folders (also for root, which permission bits do not stop: the probe is a real
    write), not a disk that fills up later."""
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise InputError(f"{path}: {folder} is a file, not a folder")
    try:
        handle, probe = tempfile.mkstemp(prefix=f".write-probe{PARTIAL}", dir=folder)
    except OSError as error:
        raise InputError(f"{path}: cannot write in {folder} ({error.strerror})") from None
    os.close(handle)
    os.unlink(probe)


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


def link_or_copy(source: str | Path, target: str | Path) -> None:
    """`source` also at `target` (inside a folder being written, e.g. `atomic_dir`'s): a hard link (the same
    bytes, no copy), or a copy where links are refused (another file system)."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode())


def _strict(value: Any) -> Any:
    """`value` with every float that is not finite (NaN, ±inf) replaced by None: JSON has no NaN, and strict
    parsers (JavaScript's among them) refuse a file that writes one."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _strict(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(item) for item in value]
    return value


def write_json(path: str | Path, value: Any) -> None:
    """Strict JSON (a figure that is not a number, e.g. the mean of no prompts, is written as null)."""
    write_text(path, json.dumps(_strict(value), indent=2, allow_nan=False) + "\n")


def _exchange(first: Path, second: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 RENAME_EXCHANGE); False where the system cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(first), at_fdcwd, os.fsencode(second), rename_exchange) == 0


def replace_dir(source: Path, target: Path) -> None:
    """Put the folder `source` at `target`, replacing what is there: also a folder another writer put there
    a moment ago (two commands under the shared lock caching the same thing), so the rename is tried first
    and a folder found there is swapped out, never checked for beforehand. Where the system can swap two
    paths in one step, `target` is never missing; elsewhere the old folder is moved aside first (two renames)."""
    try:
        os.replace(source, target)  # nothing there (or an empty folder)
        return
    except OSError as error:
        if error.errno not in (errno.ENOTEMPTY, errno.EEXIST):
            raise
    if not _exchange(source, target):
        aside = Path(tempfile.mkdtemp(prefix=f".{target.name}{PARTIAL}old-", dir=target.parent))
        os.replace(target, aside / target.name)
        os.replace(source, target)
        source = aside
    shutil.rmtree(source)  # the old folder, now at `source` (or aside)


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield an empty temporary directory beside `path`; it replaces `path` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = Path(tempfile.mkdtemp(prefix=f".{path.name}{PARTIAL}", dir=path.parent))
    try:
        yield temporary
        os.chmod(temporary, 0o777 & ~_umask())
        replace_dir(temporary, path)
    finally:
        if temporary.exists():
            shutil.rmtree(temporary)
