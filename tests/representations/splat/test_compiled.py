"""The compiled pair-list kernel (`representations.splat.compiled`): it builds here, gives the torch path's
pairs, and falls back to the torch path with one warning when it cannot be built."""

import os
import warnings

import pytest
import torch

from representations.splat import compiled
from representations.splat import composite as composite_module
from representations.splat.composite import build_pair_list
from representations.splat.dense_reference import dense_rasterize
from representations.splat.projection import project_gaussians
from representations.splat.rasterize import rasterize
from tests.representations.splat.test_rasterizer import HEIGHT, WIDTH, camera, random_scene


@pytest.fixture
def fresh_kernel(tmp_path, monkeypatch):
    """An empty kernel cache and no kernel loaded yet."""
    monkeypatch.setenv("OPENHYPE_KERNEL_CACHE", str(tmp_path / "kernels"))
    monkeypatch.delenv("OPENHYPE_PURE_TORCH", raising=False)
    monkeypatch.setattr(compiled, "_state", {})
    return tmp_path / "kernels"


def test_kernel_builds_once_and_is_reused(fresh_kernel, monkeypatch):
    functions = compiled.kernel()
    assert functions is not None and set(functions) == {torch.float32, torch.float64}
    built = sorted(fresh_kernel.glob("*.so"))
    assert len(built) == 2
    stamps = [path.stat().st_mtime_ns for path in built]
    monkeypatch.setattr(compiled, "_state", {})  # a new process: loads the cached libraries
    assert compiled.kernel() is not None
    assert [path.stat().st_mtime_ns for path in sorted(fresh_kernel.glob("*.so"))] == stamps


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("seed, opacity_floor", [(11, 0.0), (12, 0.9)])  # the second: most pixels stop early
def test_compiled_pairs_equal_the_torch_paths(monkeypatch, dtype, seed, opacity_floor):
    params = [t.detach() for t in random_scene(seed, n=150, dtype=dtype)]
    params[3] = params[3].clamp(min=opacity_floor)
    view, K = camera(dtype)
    projected = project_gaussians(*params[:3], view, K, WIDTH, HEIGHT)
    args = (projected["means2d"], projected["conics"], params[3], projected["depths"], projected["radii"],
            WIDTH, HEIGHT)
    fast = build_pair_list(*args)
    monkeypatch.setattr(composite_module, "COMPILED_ON_CPU", False)
    reference = build_pair_list(*args)
    assert set(fast) == set(reference) and fast["pix"].numel() > 500
    if opacity_floor:
        assert reference["final_transmittance"].min() < 1e-3
    for key, value in reference.items():
        if not torch.is_tensor(value):
            assert fast[key] == value, key
        elif value.dtype.is_floating_point:
            assert fast[key].dtype == value.dtype, key
            torch.testing.assert_close(fast[key], value, atol=1e-6 if dtype == torch.float32 else 1e-12, rtol=0,
                                       msg=key)
        else:
            assert fast[key].dtype == value.dtype and torch.equal(fast[key], value), key


def _renders_like_the_dense_reference():
    params = random_scene(3, n=30)
    view, K = camera()
    ours = rasterize(*params, view, K, WIDTH, HEIGHT)[:3]
    for a, b in zip(ours, dense_rasterize(*params, view, K, WIDTH, HEIGHT)):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)


def test_without_a_compiler_it_warns_once_and_renders_with_torch(fresh_kernel, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.warns(RuntimeWarning, match=r"no C compiler.*pure-torch path"):
        _renders_like_the_dense_reference()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once only
        _renders_like_the_dense_reference()
    assert not fresh_kernel.exists() or not list(fresh_kernel.glob("*.so"))


def test_a_failed_build_warns_and_leaves_no_library(fresh_kernel, tmp_path, monkeypatch):
    failing = tmp_path / "failing-cc"
    failing.write_text("#!/bin/sh\necho 'cc: fatal error: out of cheese' >&2\nexit 1\n")
    failing.chmod(0o755)
    monkeypatch.setenv("CC", str(failing))
    with pytest.warns(RuntimeWarning, match="out of cheese"):
        _renders_like_the_dense_reference()
    assert os.listdir(fresh_kernel) == []  # the temporary output was removed


def test_switched_off_without_a_warning(fresh_kernel, monkeypatch):
    monkeypatch.setenv("OPENHYPE_PURE_TORCH", "1")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert compiled.kernel() is None
        _renders_like_the_dense_reference()
