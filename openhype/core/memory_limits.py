"""What memory a command may still take, and running out of it reported as one line.

Convention: `available_bytes()` is the smaller of the machine's MemAvailable (/proc/meminfo) and the room
left in this process's memory cgroup (v2 memory.max - memory.current, v1 memory.limit_in_bytes -
memory.usage_in_bytes); None where neither can be read. `ensure_available` is called before an allocation whose
size grows with the scene (Gaussians, views): one that would not fit raises `OutOfMemoryError` naming what
needs it and the setting that bounds it, so a command ends with one line (exit 3) instead of the kernel's OOM
killer, which sends no message. `out_of_memory` tells an allocator's failure (Python's MemoryError, torch's
"can't allocate memory", CUDA's out of memory) from other errors, for the CLI's one-line report.
"""

from __future__ import annotations

import re
from pathlib import Path

from openhype.core.errors import OutOfMemoryError

GIB = 2**30
_CGROUP_FILES = (("memory.max", "memory.current"), ("memory.limit_in_bytes", "memory.usage_in_bytes"))


def _cgroup_room() -> int | None:
    """Bytes left in this process's memory cgroup (v2 or v1), or None when unlimited or unreadable."""
    try:
        lines = Path("/proc/self/cgroup").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        _, controllers, path = line.split(":", 2)
        if controllers not in ("", "memory") and "memory" not in controllers.split(","):
            continue
        root = Path("/sys/fs/cgroup") if controllers == "" else Path("/sys/fs/cgroup/memory")
        for limit_name, usage_name in _CGROUP_FILES:
            folder = root / path.lstrip("/")
            try:
                limit_text = (folder / limit_name).read_text().strip()
                usage = int((folder / usage_name).read_text())
            except (OSError, ValueError):
                continue
            if limit_text == "max" or int(limit_text) >= 2**60:
                return None
            return max(0, int(limit_text) - usage)
    return None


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


def gib(nbytes: float) -> str:
    return f"{nbytes / GIB:.1f} GiB"


def ensure_available(nbytes: int, what: str, bound: str) -> None:
    """`OutOfMemoryError` when `nbytes` for `what` do not fit in what is available; `bound` says which setting or input
    bounds it (e.g. "query.memory_mb (now 2048)")."""
    available = available_bytes()
    if available is not None and nbytes > available:
        raise OutOfMemoryError(f"out of memory: {what} needs {gib(nbytes)}, {gib(available)} is available; "
                         f"bounded by {bound}")


def out_of_memory(error: BaseException) -> bool:
    """Whether `error` is an allocator's failure (module docstring)."""
    if isinstance(error, MemoryError):
        return True
    text = str(error)
    return isinstance(error, RuntimeError) and ("can't allocate memory" in text or "out of memory" in text)


def out_of_memory_line(error: BaseException) -> str:
    """One line for an allocator's failure: the size it tried, and the settings that bound the large stages."""
    match = re.search(r"allocate (\d+) bytes", str(error))
    tried = f"an allocation of {gib(int(match.group(1)))} failed" if match else "an allocation failed"
    available = available_bytes()
    room = "" if available is None else f" ({gib(available)} available)"
    return (f"out of memory: {tried}{room}. The Gaussian path's working memory is query.memory_mb and its cache "
            "query.codebook; a splat's size is field.splat.strategy.max_gaussians (or the splat file's Gaussians)")
