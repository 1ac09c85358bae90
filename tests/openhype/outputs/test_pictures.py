"""Pictures: the Poincare projection keeps radii and distances; strips and disks are real PNGs; a run's pictures."""

import math
import shutil

import numpy as np
import pytest
import torch
from PIL import Image

from hyperbolic import lorentz
from openhype.core.config_loader import load_config
from openhype.core.errors import InputError
from openhype.core.run_store import RunStore
from openhype.outputs import pictures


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
    ball = lorentz.to_poincare(torch.from_numpy(points)).numpy()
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


def test_the_strip_shows_each_chosen_step_in_its_panel_under_its_step_number_and_one_scale():
    rng = np.random.default_rng(5)
    rgb, final = rng.uniform(size=(12, 16, 3)), rng.uniform(size=(12, 16))
    steps = rng.uniform(size=(12, 16, 20))
    steps[..., 19] += 5.0  # the coarsest step is the hottest: the colour scale must reach it
    figure = pictures.strip_figure(rgb, steps, final, levels=4, prompt="chair")
    panels = figure.axes[:-1]  # the last axis is the colour bar
    chosen = pictures.strip_steps(20, 4)
    radii = pictures.step_radii(20, 1.0)
    np.testing.assert_array_equal(panels[0].images[0].get_array(), pictures.to_uint8(rgb))
    for axis, index in zip(panels[1:-1], chosen):
        np.testing.assert_array_equal(axis.images[0].get_array(), steps[..., index])
        assert axis.get_title() == f"step {index + 1}/20\nr = {radii[index]:.2f}"  # 1 = finest, as the CLI says
    assert panels[1].get_title().startswith("step 20/20") and panels[-2].get_title().startswith("step 1/20\n")
    np.testing.assert_array_equal(panels[-1].images[0].get_array(), final)
    scales = {axis.images[0].get_clim() for axis in panels[1:]}
    assert scales == {(min(steps[..., chosen].min(), final.min()), max(steps[..., chosen].max(), final.max()))}


def test_the_disk_places_every_latent_at_its_exact_poincare_radius():
    rng = np.random.default_rng(6)
    latents = rng.normal(size=(30, 8)) * rng.uniform(0.1, 2.0, size=(30, 1))
    levels = ["part"] * 10 + ["object"] * 10 + ["room"] * 10
    figure = pictures.disk_figure(latents, levels, 1.0)
    disk = figure.axes[0]
    offsets = np.concatenate([collection.get_offsets() for collection in disk.collections])
    expected = pictures.disk_radius(pictures.origin_distances(latents, 1.0), 1.0)
    np.testing.assert_allclose(np.sort(np.linalg.norm(offsets, axis=1)), np.sort(expected), atol=1e-12)
    colours = {tuple(np.round(collection.get_facecolor()[0][:3], 6)) for collection in disk.collections}
    assert len(colours) == 3  # one colour per level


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


def test_write_run_pictures(run_copy):
    store = RunStore(run_copy)
    frame = store.scene().split("test")[1]
    prompts = pictures.default_prompts(store.scene(), frame)
    kinds = {a.prompt: a.kind for a in store.scene().synthetic.annotations(frame)}
    assert sorted(kinds[p] for p in prompts) == ["object", "part"]

    paths = pictures.write_run_pictures(store, load_config(), "splat", view=1)
    assert paths[0] == store.pictures_dir / "poincare-disk.png" and len(paths) == 1 + len(prompts)
    strip_size = pictures.strip_inches(frame.camera.height, frame.camera.width, 2 + 5)
    for path in paths:
        assert path.parent == store.pictures_dir and path.stat().st_size > 0
        with Image.open(path) as image:
            assert image.format == "PNG"
            inches = pictures.DISK_INCHES if path.name == "poincare-disk.png" else strip_size
            dpi = 110 if path.name == "poincare-disk.png" else 100
            assert image.size == (round(inches[0] * dpi), round(inches[1] * dpi))
            assert np.asarray(image).std() > 5


def test_write_run_pictures_bad_input_writes_nothing(run_copy):
    store, config = RunStore(run_copy), load_config()
    shutil.rmtree(store.field_dir("nerf"))
    before = sorted(store.pictures_dir.glob("*")) if store.pictures_dir.exists() else []
    with pytest.raises(InputError, match="test views"):
        pictures.write_run_pictures(store, config, "splat", view=7)
    with pytest.raises(InputError, match="no trained field"):
        pictures.write_run_pictures(store, config, "nerf")
    with pytest.raises(InputError, match="empty prompt"):
        pictures.write_run_pictures(store, config, "splat", prompts=["  "])
    after = sorted(store.pictures_dir.glob("*")) if store.pictures_dir.exists() else []
    assert before == after


def test_picture_names_are_readable_and_distinct_for_any_prompt():
    names = {pictures.picture_slug(p) for p in ("chair", "Chair", "stühl", "стул", "椅子", "椅", "", "chair!")}
    assert len(names) == 8
    assert pictures.picture_slug("legs of the red chair").startswith("legs-of-the-red-chair-")
    assert pictures.picture_slug("stühl").startswith("stuhl-") and pictures.picture_slug("стул").startswith("prompt-")
