"""Shared fixtures: one tiny synthetic scene, one tiny trained run and one trained run for the whole session.

`tiny_run` is synth (4 train, 2 test views, 48x36) -> preprocess -> train-ae (5 epochs) -> every registered
field trained for 2 steps with its registry smoke settings. Tests that change a run take `run_copy`
(a private copy of it), so the shared one stays as built. `trained_run` is a run trained far enough to
score above chance (12 train, 4 test views, 96x72; the auto-encoder's default epochs; a splat of 1,500
steps; about 2 minutes), built once and read only: the quality floors and the Gaussian path's margin (slow
tests) write into `trained_run_copy` (a private copy, about 120 MB, well under a second), so no result depends
on the order the tests ran in, and a test that changes the shared run or its scene fails (`fingerprint`).

Markers (pyproject.toml): `slow` (a test of more than about 10 s), `browser` (drives chromium), `ray` (starts
a local Ray), `gpu` (runs the CUDA path where torch sees a GPU, and checks the refusal where it does not).
`pytest --fast` leaves out slow, browser and ray tests: the set to run while working, in under 2 minutes on
2 cores; plain `pytest` (and CI) runs everything.
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from openhype.cli import main
from representations.registry import field_kind, registered_fields

LEFT_OUT_BY_FAST = ("slow", "browser", "ray")


def pytest_addoption(parser):
    parser.addoption("--fast", action="store_true",
                     help=f"leave out the tests marked {', '.join(LEFT_OUT_BY_FAST)} (a set of under 2 minutes)")


def pytest_collection_modifyitems(config, items):
    if not config.getoption("--fast"):
        return
    kept = [item for item in items if not any(item.get_closest_marker(name) for name in LEFT_OUT_BY_FAST)]
    left_out = [item for item in items if item not in kept]
    if left_out:
        config.hook.pytest_deselected(items=left_out)
        items[:] = kept

TINY_SCENE = ["--train-views", "4", "--test-views", "2", "--width", "48", "--height", "36",
              "--set", "synth.surface_points=1500"]


def smoke_overrides(kind: str) -> list[str]:
    """`--set field.KIND.KEY=VALUE` arguments of the kind's smoke settings (`FieldKind.smoke_settings`)."""
    return [arg for key, value in field_kind(kind).smoke_settings.items()
            for arg in ("--set", f"field.{kind}.{key}={str(value).lower() if isinstance(value, bool) else value}")]


@pytest.fixture(scope="session")
def generated_scene(tmp_path_factory):
    """A function: `SynthConfig` settings -> that synthetic scene, generated once per session and loaded."""
    from openhype.core.config import SynthConfig
    from openhype.core.data import load_scene
    from openhype.stages.synth.generate import generate_scene

    made: dict = {}

    def make(**settings):
        key = tuple(sorted(settings.items()))
        if key not in made:
            root = tmp_path_factory.mktemp("scene") / "scene"
            generate_scene(root, SynthConfig(**settings), progress=False)
            made[key] = load_scene(root)
        return made[key]

    return make


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory) -> Path:
    scene = tmp_path_factory.mktemp("tiny") / "scene"
    assert main(["synth", str(scene), *TINY_SCENE, "--quiet"]) == 0
    return scene


@pytest.fixture(scope="session")
def tiny_run(tiny_scene) -> Path:
    run = tiny_scene.parent / "run"
    assert main(["preprocess", str(tiny_scene), str(run), "--quiet"]) == 0
    assert main(["train-ae", str(run), "--epochs", "5", "--quiet"]) == 0
    for kind in registered_fields():
        assert main(["train", str(run), "--field", kind, "--steps", "2", "--quiet", *smoke_overrides(kind)]) == 0
    return run


TRAINED_SCENE = ["--train-views", "12", "--test-views", "4", "--width", "96", "--height", "72"]


def fingerprint(root: Path) -> dict[str, str]:
    """Relative path -> "folder" or the sha256 of the file, of everything under `root` but the lock files
    (a reading command may create one; it holds no data)."""
    return {str(path.relative_to(root)): "folder" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
            for path in sorted(root.rglob("*")) if path.name != ".lock"}


def changes(built: dict[str, str], now: dict[str, str]) -> list[str]:
    """The paths added, removed or rewritten between two `fingerprint`s."""
    return sorted(path for path in built.keys() | now.keys() if built.get(path) != now.get(path))


@pytest.fixture(scope="session")
def trained_root(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """The folder of the trained scene and run, built once, and its `fingerprint` as built."""
    root = tmp_path_factory.mktemp("trained")
    assert main(["synth", str(root / "scene"), *TRAINED_SCENE, "--quiet"]) == 0
    assert main(["preprocess", str(root / "scene"), str(root / "run"), "--quiet"]) == 0
    assert main(["train-ae", str(root / "run"), "--quiet"]) == 0
    assert main(["train", str(root / "run"), "--field", "splat", "--steps", "1500", "--quiet"]) == 0
    return root, fingerprint(root)


@pytest.fixture
def trained_run(trained_root) -> Iterator[Path]:
    """The shared trained run, to read only: the test fails at teardown if it or its scene changed."""
    root, built = trained_root
    assert not changes(built, fingerprint(root)), f"an earlier test changed the shared trained run {root}"
    yield root / "run"
    changed = changes(built, fingerprint(root))
    assert not changed, f"the test changed the shared trained run ({', '.join(changed)}): take trained_run_copy"


@pytest.fixture
def trained_run_copy(trained_run, tmp_path) -> Path:
    """A private copy of `trained_run` (same scene) that a test may change."""
    copy = tmp_path / "run"
    shutil.copytree(trained_run, copy, ignore=shutil.ignore_patterns(".lock"))
    return copy


@pytest.fixture
def run_copy(tiny_run, tmp_path) -> Path:
    """A private copy of `tiny_run` (same scene) that a test may change, without the decoded cache other tests
    may have left in the shared run (a test of the cache starts without one)."""
    copy = tmp_path / "run"
    shutil.copytree(tiny_run, copy, ignore=lambda folder, names: [".lock"] + (["cache"] if Path(folder) == tiny_run
                                                                              else []))
    return copy
