"""Pictures: the Poincare projection keeps radii and distances; strips and disks are real PNGs; a run's pictures."""

import argparse
import math

import numpy as np
import pytest
import torch
from PIL import Image

from hyperbolic import lorentz
from openhype import pictures
from openhype.errors import InputError
from openhype.pipeline import Run
from openhype.run_dir import RunPaths
from openhype.verbs.common import resolve_config
from tests.tiny_run import build_tiny_run


def lorentz_point(direction, distance, c):
    """Space components of the point at hyperbolic `distance` from the origin along `direction`."""
    direction = np.asarray(direction, dtype=np.float64)
    return direction / np.linalg.norm(direction) * math.sinh(math.sqrt(c) * distance) / math.sqrt(c)


@pytest.mark.parametrize("c", [0.5, 1.0, 2.0])
def test_poincare_ball_radius_is_tanh_of_half_the_distance(c):
    for distance in (0.05, 0.7, 3.0, 8.0):
        point = lorentz_point([1.0, -2.0, 0.5], distance, c)
        radius = np.linalg.norm(pictures.poincare_ball(point, c))
        assert radius == pytest.approx(math.tanh(math.sqrt(c) * distance / 2), rel=1e-12)
        assert pictures.origin_distances(point, c) == pytest.approx(distance, rel=1e-12)


@pytest.mark.parametrize("c", [0.5, 1.0, 2.0])
def test_poincare_ball_is_an_isometry(c):
    # distances in the unit ball (scaled by 1/sqrt(c)) equal the Lorentz distances
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(2, 50, 4)) * 1.5
    p, q = pictures.poincare_ball(x, c), pictures.poincare_ball(y, c)
    ball = np.arccosh(1 + 2 * ((p - q) ** 2).sum(-1) / ((1 - (p**2).sum(-1)) * (1 - (q**2).sum(-1))))
    expected = lorentz.dist(torch.from_numpy(x), torch.from_numpy(y), c=c).numpy()
    np.testing.assert_allclose(ball / math.sqrt(c), expected, rtol=1e-6)


def test_disk_projection_keeps_radii_exactly():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(40, 16)) * rng.uniform(0.01, 3.0, size=(40, 1))
    points[0] = 0.0  # the origin has no direction: it stays at the centre
    c = 1.7
    disk = pictures.disk_projection(points, c)
    distance = lorentz.dist0(torch.from_numpy(points), c=c).numpy()
    np.testing.assert_allclose(np.linalg.norm(disk, axis=-1), np.tanh(math.sqrt(c) * distance / 2), atol=1e-12)
    assert np.linalg.norm(disk[0]) < 1e-12
    assert np.all(np.linalg.norm(disk, axis=-1) < 1)


def test_disk_projection_of_two_dimensional_points_is_the_poincare_disk():
    # with D = 2 the PCA basis is orthonormal: the picture is the true disk up to rotation/reflection
    rng = np.random.default_rng(2)
    points = rng.normal(size=(30, 2)) * 2
    disk = pictures.disk_projection(points, 1.0)
    ball = pictures.poincare_ball(points, 1.0)
    pairwise = lambda a: np.linalg.norm(a[:, None] - a[None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(pairwise(disk), pairwise(ball), atol=1e-10)


def test_strip_steps_and_radii_follow_the_query_sampling():
    steps = pictures.strip_steps(20, 5)
    assert steps[0] == 19 and steps[-1] == 0 and np.all(np.diff(steps) < 0) and len(steps) == 5
    assert list(pictures.strip_steps(3, 10)) == [2, 1, 0]
    radii = pictures.step_radii(20, 1.0)
    assert radii[0] == pytest.approx(lorentz.BOUNDARY_RADIUS, rel=1e-9)
    assert radii[-1] == pytest.approx(11.1 / 20, rel=1e-9)
    assert np.all(np.diff(radii) < 0)
    assert pictures.step_radii(20, 4.0)[-1] == pytest.approx(11.1 / 20 / 2, rel=1e-9)


def test_geodesic_strip_has_the_figure_size_and_rejects_mismatched_shapes():
    rng = np.random.default_rng(3)
    rgb, steps, final = rng.uniform(size=(24, 32, 3)), rng.uniform(size=(24, 32, 20)), rng.uniform(size=(24, 32))
    image = pictures.geodesic_strip(rgb, steps, final, levels=4, prompt="chair", dpi=50)
    width_in, height_in = pictures.strip_inches(24, 32, 2 + 4)
    assert image.dtype == np.uint8 and image.shape == (round(height_in * 50), round(width_in * 50), 3)
    assert image.std() > 10  # not a blank canvas
    with pytest.raises(ValueError):
        pictures.geodesic_strip(rgb, steps[:10], final)


def test_poincare_disk_writes_a_png_of_the_figure_size(tmp_path):
    rng = np.random.default_rng(4)
    latents = rng.normal(size=(25, 8))
    levels = ["part"] * 10 + ["object"] * 10 + ["room"] * 5
    path = pictures.poincare_disk(latents, levels, 1.0, tmp_path / "disk.png", dpi=40)
    with Image.open(path) as image:
        assert image.format == "PNG"
        assert image.size == (round(pictures.DISK_INCHES[0] * 40), round(pictures.DISK_INCHES[1] * 40))
    with pytest.raises(ValueError):
        pictures.poincare_disk(latents, levels[:3], 1.0, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run_dir = build_tiny_run(tmp_path_factory.mktemp("pictures"), ("splat",))
    paths = RunPaths(run_dir)
    return Run(paths, resolve_config(argparse.Namespace(), paths))


def test_write_run_pictures(tiny_run):
    frame = tiny_run.scene.split("test")[1]
    prompts = pictures.default_prompts(tiny_run.scene, frame)
    kinds = {a.prompt: a.kind for a in tiny_run.scene.synthetic.annotations(frame)}
    assert sorted(kinds[p] for p in prompts) == ["object", "part"]

    paths = pictures.write_run_pictures(tiny_run, "splat", view=1)
    assert paths[0] == tiny_run.paths.pictures / "poincare-disk.png" and len(paths) == 1 + len(prompts)
    strip_size = pictures.strip_inches(frame.camera.height, frame.camera.width, 2 + 5)
    for path in paths:
        assert path.parent == tiny_run.paths.pictures and path.stat().st_size > 0
        with Image.open(path) as image:
            assert image.format == "PNG"
            inches = pictures.DISK_INCHES if path.name == "poincare-disk.png" else strip_size
            dpi = 110 if path.name == "poincare-disk.png" else 100
            assert image.size == (round(inches[0] * dpi), round(inches[1] * dpi))
            assert np.asarray(image).std() > 5


def test_write_run_pictures_bad_input_writes_nothing(tiny_run):
    before = sorted(tiny_run.paths.pictures.glob("*")) if tiny_run.paths.pictures.exists() else []
    with pytest.raises(InputError, match="test views"):
        pictures.write_run_pictures(tiny_run, "splat", view=7)
    with pytest.raises(InputError, match="field.pt"):
        pictures.write_run_pictures(tiny_run, "nerf")
    with pytest.raises(InputError, match="empty prompt"):
        pictures.write_run_pictures(tiny_run, "splat", prompts=["  "])
    after = sorted(tiny_run.paths.pictures.glob("*")) if tiny_run.paths.pictures.exists() else []
    assert before == after
