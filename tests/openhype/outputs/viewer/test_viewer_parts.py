"""The viewer's parts without a browser: poses, splat arrays and colours, the newest-job worker."""

import math
import threading
import time

import numpy as np
import pytest
import torch

from openhype.outputs.viewer.cameras import (
    browser_camera,
    camera_to_world,
    look_at_point,
    pixel_at,
    pose_of,
    up_direction,
    vertical_fov,
)
from openhype.outputs.viewer.splats import coloured, rotation_matrices, splat_arrays
from openhype.outputs.viewer.worker import LatestWorker
from openhype.stages.synth.cameras import look_at
from representations.base import Camera
from representations.sh import SH_C0
from representations.splat.gaussians import Gaussians


def _camera(position, target, width=64, height=48, focal=50.0) -> Camera:
    c2w = torch.as_tensor(look_at(np.asarray(position, float), np.asarray(target, float)), dtype=torch.float32)
    return Camera(focal, focal, width / 2, height / 2, width, height, c2w)


def test_a_pose_survives_the_trip_through_viser_and_back():
    camera = _camera([2.0, -1.0, 1.5], [0.0, 0.2, 0.5])
    wxyz, position = pose_of(camera)
    assert np.linalg.norm(wxyz) == pytest.approx(1.0)
    torch.testing.assert_close(camera_to_world(wxyz, position), camera.camera_to_world, atol=1e-6, rtol=0)


def test_a_browser_view_becomes_a_pinhole_camera_with_its_field_of_view():
    source = _camera([2.0, 1.0, 1.0], [0.0, 0.0, 0.5])
    wxyz, position = pose_of(source)
    camera = browser_camera(wxyz, position, vertical_fov(source), 64 / 48, 128)
    assert (camera.width, camera.height) == (128, 96)
    assert vertical_fov(camera) == pytest.approx(vertical_fov(source))
    torch.testing.assert_close(camera.camera_to_world, source.camera_to_world, atol=1e-6, rtol=0)
    assert pixel_at(camera, (0.0, 0.0)) == (0, 0) and pixel_at(camera, (1.0, 1.0)) == (127, 95)
    assert pixel_at(camera, (0.5, 0.25)) == (64, 24)
    # the centre pixel at depth 2 lies 2 m along the optical axis
    point = camera.points_at_depth(torch.tensor([2.0]), torch.tensor([48 * 128 + 64]))[0].double().numpy()
    axis = source.camera_to_world[:3, 2].double().numpy()
    np.testing.assert_allclose(point, position + 2.0 * axis, atol=0.02)


def test_the_scene_up_is_the_cameras_mean_up_and_the_look_at_is_on_the_axis():
    cameras = [_camera([3 * math.cos(a), 3 * math.sin(a), 1.5], [0, 0, 0.5]) for a in np.linspace(0, 6, 7)]
    up = up_direction(cameras)
    assert up[2] > 0.9 and np.linalg.norm(up) == pytest.approx(1.0)
    target = look_at_point(cameras[0], np.array([0.0, 0.0, 0.5]))
    np.testing.assert_allclose(target, [0.0, 0.0, 0.5], atol=1e-5)


def _gaussians(n=5, seed=0) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    return Gaussians(means=torch.randn(n, 3, generator=g), quats=torch.randn(n, 4, generator=g),
                     log_scales=torch.randn(n, 3, generator=g) - 2, opacity_logits=torch.randn(n, generator=g),
                     sh0=torch.randn(n, 1, 3, generator=g) * 3, shN=torch.zeros(n, 0, 3),
                     features=torch.randn(n, 4, generator=g))


def test_splat_arrays_are_world_covariances_dc_colours_and_sigmoid_opacities():
    gaussians = _gaussians()
    arrays = splat_arrays(gaussians)
    rotation = rotation_matrices(gaussians.quats)
    torch.testing.assert_close(rotation @ rotation.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(5, 3, 3))
    scales = gaussians.log_scales.double().exp()
    for i in range(5):  # Sigma v = s^2 v along each rotated axis
        for axis in range(3):
            v = rotation[i, :, axis].numpy()
            np.testing.assert_allclose(arrays.covariances[i] @ v, scales[i, axis].item() ** 2 * v, atol=1e-6)
    expected = np.clip(0.5 + SH_C0 * gaussians.sh0[:, 0].numpy(), 0, 1)
    np.testing.assert_allclose(arrays.rgbs, expected, atol=1e-6)
    assert arrays.rgbs.min() == 0.0 and arrays.rgbs.max() == 1.0  # the clamp did something here
    np.testing.assert_allclose(arrays.opacities[:, 0], torch.sigmoid(gaussians.opacity_logits).numpy(), atol=1e-6)
    assert arrays.centers.shape == (5, 3) and arrays.opacities.shape == (5, 1) and len(arrays) == 5


# the turbo colour map (Google's, as matplotlib tabulates it in 256 entries) at entries 0, 128, 192 and 255
TURBO = {0: (0.18995, 0.07176, 0.23217), 128: (0.64362, 0.98999, 0.23356), 192: (0.9836, 0.49291, 0.12849),
         255: (0.4796, 0.01583, 0.01055)}


def test_show_modes_colour_by_rgb_relevancy_or_their_blend():
    rgb = np.full((4, 3), 0.5, np.float32)
    relevancy = np.array([0.0, 128.5 / 256, 192.5 / 256, 1.0])  # the middle of each entry, min-max scaled
    np.testing.assert_array_equal(coloured(rgb, relevancy, "RGB"), rgb)
    np.testing.assert_array_equal(coloured(rgb, None, "both"), rgb)
    heat = coloured(rgb, relevancy, "relevancy")
    np.testing.assert_allclose(heat, np.array(list(TURBO.values())), atol=1e-5)
    both = coloured(rgb, relevancy, "both")
    np.testing.assert_allclose(both[0], rgb[0], atol=1e-6)  # the least relevant: its own colour
    np.testing.assert_allclose(both[3], heat[3], atol=1e-6)  # the most relevant: the heat colour
    halfway = coloured(rgb[:3], np.array([0.0, 192.5 / 256, 1.0]), "both")[1]  # weight 2 x 0.752 - 1 = 0.504
    weight = 2 * 192.5 / 256 - 1
    np.testing.assert_allclose(halfway, (1 - weight) * rgb[1] + weight * np.array(TURBO[192]), atol=1e-5)
    with pytest.raises(ValueError):
        coloured(rgb, relevancy, "depth")


def test_the_worker_runs_only_the_newest_job_of_a_kind_and_survives_errors():
    done, errors, gate = [], [], threading.Event()

    def slow(job):
        gate.wait(5)
        done.append(("a", job))

    def failing(job):
        raise RuntimeError(f"bad {job}")

    worker = LatestWorker("test", {"a": slow, "b": failing}, lambda kind, error: errors.append(str(error)))
    try:
        worker.submit("a", 0)
        time.sleep(0.2)  # job 0 is running, held by the gate
        for job in range(1, 6):
            worker.submit("a", job)
        worker.submit("b", 1)
        gate.set()
        assert worker.wait_idle(5)
        assert done == [("a", 0), ("a", 5)] and errors == ["bad 1"]
        worker.submit("a", 7)
        assert worker.wait_idle(5) and done[-1] == ("a", 7)
    finally:
        worker.stop()


def test_a_waiting_handler_gives_way_at_once_to_a_newer_job():
    import threading
    import time

    answers, released = [], threading.Event()

    def waits(job):
        started = time.monotonic()
        answers.append((job, worker.settled("a", 5.0) if job == "typed" else None, time.monotonic() - started))
        released.set()

    worker = LatestWorker("test", {"a": waits}, lambda kind, error: None)
    try:
        worker.submit("a", "typed")
        time.sleep(0.2)  # the handler is waiting for typing to pause
        worker.submit("a", "enter")
        assert released.wait(2.0)
        job, settled, seconds = answers[0]
        assert job == "typed" and settled is False and seconds < 1.0  # not the whole 5 s
        assert worker.wait_idle(10.0)
        assert answers[1][0] == "enter"
    finally:
        worker.stop()
