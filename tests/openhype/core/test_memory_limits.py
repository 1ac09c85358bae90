"""`openhype.core.memory_limits`: what may still be allocated, and running out of memory told in one line."""

import re
from pathlib import Path

import pytest

from openhype.cli import main
from openhype.core import memory_limits
from openhype.core.errors import EXIT_BAD_INPUT, EXIT_OUT_OF_MEMORY, OutOfMemoryError
from openhype.core.memory_limits import available_bytes, ensure_available, out_of_memory

TORCH_FAILURE = ("[enforce fail at alloc_cpu.cpp:117] data. DefaultCPUAllocator: can't allocate memory: you tried "
                 "to allocate 45639628800 bytes. Error code 12 (Cannot allocate memory)")


def test_what_may_be_allocated_is_at_most_the_machines_memory():
    total = int(re.search(r"^MemTotal:\s+(\d+) kB", Path("/proc/meminfo").read_text(), re.MULTILINE).group(1)) * 1024
    available = available_bytes()
    assert available is not None and 0 < available <= total


def test_an_allocation_that_does_not_fit_is_refused_naming_its_bound():
    ensure_available(1024, "a small thing", "nothing")
    with pytest.raises(OutOfMemoryError, match=r"out of memory: the cache needs .* GiB, .* GiB is available; "
                                               r"bounded by query.codebook \(now 5\)"):
        ensure_available(2**62, "the cache", "query.codebook (now 5)")


def test_allocator_failures_are_told_from_other_errors():
    assert out_of_memory(MemoryError()) and out_of_memory(RuntimeError(TORCH_FAILURE))
    assert out_of_memory(RuntimeError("CUDA out of memory. Tried to allocate 2.00 GiB"))
    assert not out_of_memory(RuntimeError("shape '[2, 3]' is invalid")) and not out_of_memory(ValueError("x"))


def test_the_cli_reports_an_allocation_failure_in_one_line_and_exit_3(run_copy, capsys, monkeypatch):
    import openhype.outputs.evaluation as evaluation

    def fails(*args, **kwargs):
        raise RuntimeError(TORCH_FAILURE)

    monkeypatch.setattr(evaluation, "evaluate_field", fails)
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet"]) == EXIT_OUT_OF_MEMORY == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "out of memory: an allocation of 42.5 GiB failed" in err
    assert "query.memory_mb" in err and "Traceback" not in err
    assert not (run_copy / "eval" / "splat").exists()


def test_an_out_of_memory_refusal_exits_3_and_bad_input_still_exits_2(run_copy, tmp_path, capsys, monkeypatch):
    # a script tells "use a bigger machine" from "fix the input" by the exit code alone
    monkeypatch.setattr(memory_limits, "available_bytes", lambda: 2**20)  # 1 MiB left: the Gaussian path refuses
    out = tmp_path / "scored.ply"
    assert main(["query", str(run_copy), "chair", "--field", "splat", "--gaussians", str(out)]) == EXIT_OUT_OF_MEMORY
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "openhype query: error: out of memory: " in err and "bounded by" in err
    assert not out.exists()
    assert main(["query", str(run_copy), "chair", "--field", "splat", "--set", "query.no_such_key=1"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "query.no_such_key" in err and "out of memory" not in err
