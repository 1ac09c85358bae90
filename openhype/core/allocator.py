"""How the process's C allocator treats freed memory: kept for reuse instead of handed back to the system.

Convention: `keep_freed_memory()` is called once at the start of a process that trains or evaluates (the
console script, a sweep task); it is idempotent and does nothing where the C library is not glibc.

Why: a training step of the CPU rasteriser allocates and frees tens of megabytes of pair arrays. glibc
maps blocks above its mmap threshold fresh from the kernel and unmaps them on free, and trims the top of
its heap, so every step first-touches new pages; in this project's 2-core VM those page faults cost as
much as the arithmetic. With the mmap threshold at its maximum (32 MiB) and trimming off, freed blocks
are reused. Measured on the demo field (61k Gaussians, 192x144, compiled pair list): 330-341 ms per
full-resolution training step before, 178-246 ms after (docs/results/rasteriser.md). The
cost: the process keeps its peak heap until it exits.
"""

from __future__ import annotations

import ctypes
import functools

_M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # glibc's largest allowed value on 64-bit systems
_TRIM_NEVER = 2**31 - 1  # an int: mallopt takes one; 2 GiB of free heap top before any is returned


@functools.cache
def keep_freed_memory() -> bool:
    """Tune glibc's malloc to reuse freed blocks; True when it took effect (glibc), False elsewhere."""
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library the interpreter itself runs on
    except (OSError, AttributeError):  # not glibc (macOS, musl without mallopt): leave the allocator alone
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX)) and bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_NEVER))
