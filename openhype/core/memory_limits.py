"""What memory a command may still take, and running out of it reported as one line.

Convention: `available_bytes()` is the smaller of the machine's MemAvailable (/proc/meminfo) and the room
left in this process's memory cgroups, at every level from its own up to the root (a parent's limit binds
its children): v2 memory.max - memory.current, v1 memory.limit_in_bytes - memory.usage_in_bytes, the
usage less its inactive page cache (memory.stat), which the kernel reclaims before it runs out, as
MemAvailable counts it; None where nothing can be read. `ensure_available` is called before an allocation whose
size grows with the scene (Gaussians, views): one that would not fit raises `OutOfMemoryError` naming what
needs it and the setting that bounds it, so a command ends with one line (exit 3) instead of the kernel's OOM
killer, which sends no message. A stage that works in groups asks `granted` instead: what its work needs
(capped by its setting) where that fits, else less, its groups shrunk, down to its smallest group.
`out_of_memory` tells an allocator's failure (Python's MemoryError, torch's "can't allocate memory", CUDA's
out of memory) from other errors, for the CLI's one-line report.
"""

from __future__ import annotations

import re
from pathlib import Path

from openhype.core.errors import OutOfMemoryError

GIB = 2**30
_PROC_CGROUP = Path("/proc/self/cgroup")  # which cgroups this process is in
_V1_ROOT = Path("/sys/fs/cgroup/memory")
_V2_ROOTS = (Path("/sys/fs/cgroup"), Path("/sys/fs/cgroup/unified"))  # unified, or hybrid's v2 beside v1
# (limit, usage, the memory.stat key of the page cache the kernel reclaims first): v1 and v2
_V1_FILES = ("memory.limit_in_bytes", "memory.usage_in_bytes", "total_inactive_file")
_V2_FILES = ("memory.max", "memory.current", "inactive_file")


def _levels(root: Path, path: str) -> list[Path]:
    """The cgroup folder of `path` under `root` and its ancestors up to `root` (a parent's limit binds its
    children), those that exist: a container that mounts only its own cgroup still finds the mount's."""
    folder = root / path.strip("/")
    chain = [folder, *folder.parents]
    return [level for level in chain[:chain.index(root) + 1] if level.is_dir()]


def _level_room(folder: Path, files: tuple[str, str, str]) -> int | None:
    """Bytes left under one cgroup's limit: limit - (usage - its inactive page cache); None when unlimited or
    unreadable."""
    limit_name, usage_name, inactive_key = files
    try:
        limit_text = (folder / limit_name).read_text().strip()
        if limit_text == "max" or int(limit_text) >= 2**60:
            return None
        usage = int((folder / usage_name).read_text())
        stat = (folder / "memory.stat").read_text()
    except (OSError, ValueError):
        return None
    match = re.search(rf"^{inactive_key} (\d+)$", stat, re.MULTILINE)
    reclaimable = int(match.group(1)) if match else 0
    return max(0, int(limit_text) - max(0, usage - reclaimable))


def _cgroup_room() -> int | None:
    """Bytes left in this process's memory cgroups (v1 and v2, every level up to the root): the least of them,
    or None when none is limited or none can be read."""
    try:
        lines = _PROC_CGROUP.read_text().splitlines()
    except OSError:
        return None
    rooms = []
    for line in lines:
        _, controllers, path = line.split(":", 2)
        if controllers == "":
            places = [(root, _V2_FILES) for root in _V2_ROOTS]
        elif "memory" in controllers.split(","):
            places = [(_V1_ROOT, _V1_FILES)]
        else:
            continue
        for root, files in places:
            rooms += [room for level in _levels(root, path) if (room := _level_room(level, files)) is not None]
    return min(rooms) if rooms else None


def available_bytes() -> int | None:
    """What this process may still allocate (module docstring)."""
    candidates = []
    try:
        match = re.search(r"^MemAvailable:\s+(\d+) kB", Path("/proc/meminfo").read_text(), re.MULTILINE)
        if match:
            candidates.append(int(match.group(1)) * 1024)
    except OSError:
        pass
    room = _cgroup_room()
    if room is not None:
        candidates.append(room)
    return min(candidates) if candidates else None


def size_text(nbytes: float) -> str:
    """"2.0 GiB"; below a tenth of a GiB in MiB ("12.3 MiB"), so a small need does not read as 0.0 GiB."""
    return f"{nbytes / GIB:.1f} GiB" if nbytes >= GIB / 10 else f"{nbytes / 2**20:.1f} MiB"


def ensure_available(nbytes: int, what: str, bound: str) -> None:
    """`OutOfMemoryError` when `nbytes` for `what` do not fit in what is available; `bound` says which setting or input
    bounds it (e.g. "query.memory_mb (now 2048)")."""
    available = available_bytes()
    if available is not None and nbytes > available:
        raise OutOfMemoryError(f"out of memory: {what} needs {size_text(nbytes)}, {size_text(available)} is "
                               f"available; bounded by {bound}")


def granted(wanted: int, smallest: int, what: str, bound: str) -> int:
    """The bytes a stage that works in groups may take: `wanted` (what its whole work needs, capped by its
    setting) where it fits in half of what is available (the other half is for what it allocates beside its
    groups), else that half, never less than `smallest` (its smallest workable group); `OutOfMemoryError`, as
    `ensure_available`'s, only when even `smallest` does not fit in all that is available."""
    available = available_bytes()
    if available is None or 2 * wanted <= available:
        return wanted
    ensure_available(smallest, f"{what} (its smallest group)", bound)
    return max(smallest, available // 2)


def out_of_memory(error: BaseException) -> bool:
    """Whether `error` is an allocator's failure (module docstring)."""
    if isinstance(error, MemoryError):
        return True
    text = str(error)
    return isinstance(error, RuntimeError) and ("can't allocate memory" in text or "out of memory" in text)


def out_of_memory_line(error: BaseException) -> str:
    """One line for an allocator's failure: the size it tried, and the settings that bound the large stages."""
    match = re.search(r"allocate (\d+) bytes", str(error))
    tried = f"an allocation of {size_text(int(match.group(1)))} failed" if match else "an allocation failed"
    available = available_bytes()
    room = "" if available is None else f" ({size_text(available)} available)"
    return (f"out of memory: {tried}{room}. The Gaussian path's working memory is query.memory_mb and its cache "
            "query.codebook; a splat's size is field.splat.strategy.max_gaussians (or the splat file's Gaussians)")
