"""bench_segments: the verb's tree, then the dendrogram of `openhype segment` cut at its part cut and at every
count, scored; its --counts checked."""

import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.bench_segments import counts_of
from openhype.core.errors import InputError

ROOT = Path(__file__).resolve().parents[2]


def test_counts_are_whole_numbers_of_at_least_one():
    assert counts_of("8, 16,32") == [8, 16, 32]
    for bad in ("8,x", "", "0,4", "-2"):
        with pytest.raises(InputError, match="--counts"):
            counts_of(bad)


@pytest.mark.slow
def test_on_the_tiny_run_it_prints_the_verbs_tree_the_part_cut_and_each_count(tiny_run):
    done = subprocess.run([sys.executable, "benchmarks/bench_segments.py", str(tiny_run), "--counts", "2,3"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines[1].startswith("the verb's tree") and lines[2].startswith("part cut of the dendrogram") \
        and lines[3].startswith("2 segments") and lines[4].startswith("3 segments"), lines
    assert all("objects recall@0.5" in line and "parts recall@0.5" in line for line in lines[1:])
