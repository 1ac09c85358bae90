"""`openhype.core.memory_limits`: what may still be allocated, and running out of memory told in one line."""

import re
from pathlib import Path

import pytest

from openhype.cli import main
from openhype.core import memory_limits
from openhype.core.errors import EXIT_BAD_INPUT, EXIT_OUT_OF_MEMORY, OutOfMemoryError
from openhype.core.memory_limits import GIB, available_bytes, ensure_available, granted, out_of_memory

MB = 2**20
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


def cgroup_tree(root: Path, levels: dict[str, tuple[str, int, int]], files: tuple[str, str, str]) -> None:
    """Folders under `root` with each level's (limit, usage, inactive page cache) in `files`' names."""
    limit_name, usage_name, inactive_key = files
    for path, (limit, usage, inactive) in levels.items():
        folder = root / path
        folder.mkdir(parents=True, exist_ok=True)
        (folder / limit_name).write_text(f"{limit}\n")
        (folder / usage_name).write_text(f"{usage}\n")
        (folder / "memory.stat").write_text(f"cache 1\n{inactive_key} {inactive}\nactive_file 7\n")


UNLIMITED_V1 = "9223372036854771712"


def test_a_cgroup_v1_limit_binds_from_any_level_above_the_process(tmp_path, monkeypatch):
    # the process's own cgroup is unlimited; its parent's 1 GiB binds it: 1 GiB - (300 MB - 100 MB of inactive cache)
    root = tmp_path / "memory"
    cgroup_tree(root, {"": (UNLIMITED_V1, 5 * GIB, 0), "jobs": ("1073741824", 300 * MB, 100 * MB),
                       "jobs/mine": (UNLIMITED_V1, 250 * MB, 90 * MB)}, memory_limits._V1_FILES)
    proc = tmp_path / "cgroup"
    proc.write_text("5:cpu,cpuacct:/jobs/mine\n4:memory:/jobs/mine\n0::/\n")
    monkeypatch.setattr(memory_limits, "_PROC_CGROUP", proc)
    monkeypatch.setattr(memory_limits, "_V1_ROOT", root)
    monkeypatch.setattr(memory_limits, "_V2_ROOTS", (tmp_path / "v2",))
    assert memory_limits._cgroup_room() == GIB - 200 * MB
    assert available_bytes() == min(GIB - 200 * MB, meminfo_available())
    # its own limit, when lower, is the one that binds; usage past the limit leaves nothing
    cgroup_tree(root, {"jobs/mine": ("524288000", 250 * MB, 90 * MB)}, memory_limits._V1_FILES)
    assert memory_limits._cgroup_room() == 500 * MB - 160 * MB
    cgroup_tree(root, {"jobs/mine": ("524288000", 700 * MB, 0)}, memory_limits._V1_FILES)
    assert memory_limits._cgroup_room() == 0


def test_a_cgroup_v2_memory_max_binds_and_unlimited_everywhere_is_none(tmp_path, monkeypatch):
    root = tmp_path / "v2"
    cgroup_tree(root, {"user.slice": ("max", 2 * GIB, 0), "user.slice/job": ("1610612736", 600 * MB, 100 * MB)},
                memory_limits._V2_FILES)
    proc = tmp_path / "cgroup"
    proc.write_text("0::/user.slice/job\n")
    monkeypatch.setattr(memory_limits, "_PROC_CGROUP", proc)
    monkeypatch.setattr(memory_limits, "_V2_ROOTS", (root, tmp_path / "unified"))
    assert memory_limits._cgroup_room() == 1536 * MB - 500 * MB
    cgroup_tree(root, {"user.slice/job": ("max", 600 * MB, 0)}, memory_limits._V2_FILES)
    assert memory_limits._cgroup_room() is None


def test_a_stage_that_works_in_groups_is_granted_what_it_needs_or_half_of_what_is_left(monkeypatch):
    monkeypatch.setattr(memory_limits, "available_bytes", lambda: GIB)
    assert granted(100 * MB, MB, "the groups", "a setting") == 100 * MB  # never more than it needs
    assert granted(2 * GIB, MB, "the groups", "a setting") == GIB // 2  # shrunk, not refused
    assert granted(700 * MB, MB, "the groups", "a setting") == GIB // 2  # half is left for what is beside them
    assert granted(2 * GIB, 900 * MB, "the groups", "a setting") == 900 * MB  # its smallest group still fits
    with pytest.raises(OutOfMemoryError, match=r"out of memory: the groups \(its smallest group\) needs 1.5 GiB, "
                                               r"1.0 GiB is available; bounded by a setting"):
        granted(2 * GIB, 1536 * MB, "the groups", "a setting")
    monkeypatch.setattr(memory_limits, "available_bytes", lambda: None)  # nothing readable: what it needs
    assert granted(2 * GIB, MB, "the groups", "a setting") == 2 * GIB


def meminfo_available() -> int:
    return int(re.search(r"^MemAvailable:\s+(\d+) kB", Path("/proc/meminfo").read_text(), re.MULTILINE).group(1)) * 1024
