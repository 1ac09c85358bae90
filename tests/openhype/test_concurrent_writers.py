"""Commands on one run at once: those that only add their own artifacts (eval, query, render, segment, export,
the viewer's start) share RUN/.lock; those that replace artifacts (train and the rest) hold it alone, so
train's clean-up of a killed writer's temporaries never deletes a working command's files."""

import fcntl
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from openhype.cli import main
from openhype.core.run_store import RunStore
from tests.openhype.test_bad_input import fails_cleanly
from tests.openhype.test_faults import READ_ONLY


def held(run) -> bool:
    """Whether some process holds RUN/.lock (shared or exclusive)."""
    handle = os.open(run / ".lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(handle)


def test_shared_holders_admit_each_other_and_keep_the_exclusive_one_out(run_copy):
    store = RunStore(run_copy)
    with store.lock("eval", shared=True), store.lock("query", shared=True):
        with pytest.raises(Exception, match="in use by `openhype query`"):
            with store.lock("train"):
                pass
    with store.lock("train"):
        with pytest.raises(Exception, match="in use by `openhype train`"):
            with store.lock("eval", shared=True):
                pass
    assert (run_copy / ".lock").exists() and not held(run_copy)  # kept, not unlinked, and free


def test_a_shared_holder_does_not_clear_temporaries_and_the_exclusive_one_does(run_copy):
    partial = run_copy / "eval" / ".results.json.partial-abc"
    partial.parent.mkdir(exist_ok=True)
    partial.write_text("{}")
    with RunStore(run_copy).lock("eval", shared=True):
        assert partial.exists()
    with RunStore(run_copy).lock("train"):
        assert not partial.exists()  # what a killed writer left


@pytest.mark.slow
def test_train_started_during_eval_is_refused_and_eval_loses_nothing(run_copy, capsys):
    results = run_copy / "eval" / "splat" / "results.json"
    results.unlink(missing_ok=True)
    evaluation = subprocess.Popen([sys.executable, "-m", "openhype.cli", "eval", str(run_copy), "--field", "splat",
                                   "--3d", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not held(run_copy) and evaluation.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert evaluation.poll() is None, "eval finished before train could start"
    fails_cleanly(["train", str(run_copy), "--field", "splat", "--steps", "3", "--force", "--quiet"], capsys,
                  "in use by `openhype eval`")
    out, err = evaluation.communicate(timeout=300)
    assert evaluation.returncode == 0, err[-2000:]
    assert results.exists() and "eval: splat" in out
    assert not [path for path in run_copy.rglob("*") if ".partial-" in path.name]
    # and once eval is done, train runs
    assert main(["train", str(run_copy), "--field", "splat", "--steps", "3", "--force", "--quiet"]) == 0


@pytest.mark.slow
def test_two_evals_at_once_both_finish(run_copy):
    commands = [[sys.executable, "-m", "openhype.cli", "eval", str(run_copy), "--field", kind, "--quiet"]
                for kind in ("splat", "nerf")]
    running = [subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
               for command in commands]
    for process in running:
        out, err = process.communicate(timeout=300)
        assert process.returncode == 0, err[-2000:]
    assert (run_copy / "eval" / "splat" / "results.json").exists()
    assert (run_copy / "eval" / "nerf" / "results.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize("lock_file", [True, False])
def test_a_read_only_run_is_read_under_no_lock(run_copy, tmp_path, lock_file):
    # a real read-only mount (tests/openhype/test_faults.py's): no lock file can be made there, and none is
    # needed, as nothing can write there; a reading verb with its output elsewhere still answers
    (run_copy / ".lock").unlink(missing_ok=True)
    if lock_file:
        (run_copy / ".lock").touch()  # one left by an earlier command: opened read-only
    out = tmp_path / "render.png"
    command = [sys.executable, "-m", "openhype.cli", "render", str(run_copy), "--field", "splat", "--out", str(out)]
    done = subprocess.run([*READ_ONLY, str(run_copy), str(run_copy), *command], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert out.exists() and (run_copy / ".lock").exists() == lock_file


def test_a_reader_that_caches_second_takes_the_place_of_the_folder_the_first_just_made(tmp_path, monkeypatch):
    """eval, query and view (the shared lock) each cache RUN/cache/NAME-FEATURES: the other one finishes between
    this one's last file and its rename, every time (the rename is hooked), and both end without an error."""
    store = RunStore(tmp_path / "run")
    arrays = {"decoded": np.ones((3, 2, 4), np.float16), "canonical": np.zeros((2, 4), np.float16),
              "index": np.arange(5, dtype=np.int32)}
    folder, real, others = store.gaussian_cache_dir("splat", "lifted"), os.replace, []

    def other_reader_first(source, target):
        if os.fspath(target) == os.fspath(folder) and not others:
            others.append(source)
            store.save_decoded_gaussians("splat", "lifted", "key", {}, arrays)  # the other reader, whole
            assert (folder / "decoded.npy").exists()
        return real(source, target)

    monkeypatch.setattr(os, "replace", other_reader_first)
    store.save_decoded_gaussians("splat", "lifted", "key", {}, arrays)
    assert others, "the hook never ran"
    cached = store.decoded_gaussians("splat", "lifted", "key")
    assert {part: value.tolist() for part, value in cached.items()} == {p: v.tolist() for p, v in arrays.items()}
    assert sorted(path.name for path in folder.parent.iterdir()) == [folder.name]  # no temporary left
