"""`openhype.core.allocator`: glibc's malloc keeps freed blocks for reuse."""

import ctypes
import ctypes.util
import subprocess
import sys

from openhype.core import allocator


def test_takes_effect_on_glibc_and_is_idempotent():
    # run in a fresh interpreter: the setting is process-wide, and this process's allocator is left alone
    code = ("from openhype.core.allocator import keep_freed_memory as k; a = k(); b = k(); "
            "print(a, b)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    glibc = hasattr(ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6"), "gnu_get_libc_version")
    assert out == ([str(glibc)] * 2)
    assert glibc  # this project's machines run Debian


def test_without_mallopt_it_leaves_the_allocator_alone(monkeypatch):
    class NoMallopt:
        def __getattr__(self, name):
            raise AttributeError(name)

    monkeypatch.setattr(allocator.ctypes, "CDLL", lambda *_: NoMallopt())
    allocator.keep_freed_memory.cache_clear()
    try:
        assert allocator.keep_freed_memory() is False
    finally:
        allocator.keep_freed_memory.cache_clear()  # the next caller in this process asks glibc again
