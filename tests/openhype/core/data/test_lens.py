"""Distortion: each lens model, written as a capture of each format that carries it, loads as a pinhole camera
whose undistorted image agrees with the scene rendered through that pinhole camera.

The scene is a textured plane facing the camera at depth 1 (its image is a function of the normalised image
coordinates, so a view through any lens is rendered exactly: pixel -> ray by pycolmap's `cam_from_img`, 3x3
samples a pixel). The texture's waves are about 10 px long, so half a pixel of error in the undistortion
costs well over 10 dB.
"""

from __future__ import annotations

import json

import numpy as np
import pycolmap
import pytest
from PIL import Image

from openhype.core.data import load_scene
from openhype.core.data.lens import Lens, _tables

WIDTH, HEIGHT, FOCAL = 96, 72, 80.0
AGREEMENT_DB = 30.0  # undistorted against the pinhole render (it scores 39-41 dB; the raw captures 17-26 dB)
MARGIN_DB = 10.0  # the undistorted image beats the raw capture by at least this
# COLMAP models and their parameters (COLMAP's order), moderate distortion of both signs
LENSES = {
    "SIMPLE_RADIAL": (FOCAL, 48.0, 36.0, -0.12),
    "RADIAL": (FOCAL, 47.0, 37.0, 0.10, -0.03),
    "OPENCV": (FOCAL, 82.0, 48.5, 35.5, -0.10, 0.02, 0.003, -0.002),
    "FULL_OPENCV": (FOCAL, 81.0, 48.0, 36.0, -0.10, 0.02, 0.002, -0.001, 0.01, 0.05, 0.0, 0.0),
    "OPENCV_FISHEYE": (FOCAL, 80.5, 48.0, 36.0, 0.08, 0.02, -0.01, 0.002),
    "SIMPLE_RADIAL_FISHEYE": (FOCAL, 48.0, 36.0, 0.10),
    "RADIAL_FISHEYE": (FOCAL, 48.0, 36.0, 0.08, 0.02),
}
# nerfstudio / instant-ngp keys of the models transforms.json carries (its k3 only: no rational k4)
LENSES_OF_TRANSFORMS = {**LENSES, "FULL_OPENCV": (FOCAL, 81.0, 48.0, 36.0, -0.10, 0.02, 0.002, -0.001, 0.01,
                                                  0.0, 0.0, 0.0)}
TRANSFORMS = {
    "OPENCV": lambda p: {"fl_x": p[0], "fl_y": p[1], "cx": p[2], "cy": p[3], "k1": p[4], "k2": p[5],
                         "p1": p[6], "p2": p[7]},
    "FULL_OPENCV": lambda p: {"camera_model": "OPENCV", "fl_x": p[0], "fl_y": p[1], "cx": p[2], "cy": p[3],
                              "k1": p[4], "k2": p[5], "p1": p[6], "p2": p[7], "k3": p[8]},
    "OPENCV_FISHEYE": lambda p: {"camera_model": "OPENCV_FISHEYE", "fl_x": p[0], "fl_y": p[1], "cx": p[2],
                                 "cy": p[3], "k1": p[4], "k2": p[5], "k3": p[6], "k4": p[7]},
}


def texture(rays: np.ndarray) -> np.ndarray:
    """(N, 3) colour in [0, 1] of the plane at normalised image coordinates `rays (N, 2)`."""
    phase = 2 * np.pi * FOCAL / 10.0
    x, y = rays[:, 0], rays[:, 1]
    return np.stack([0.5 + 0.4 * np.sin(phase * x), 0.5 + 0.4 * np.sin(phase * (0.6 * x + 0.8 * y)),
                     0.5 + 0.2 * np.sin(phase * 0.7 * y) + 0.2 * np.cos(phase * 0.5 * x)], 1)


def render(rays_of) -> np.ndarray:
    """(H, W, 3) uint8 view, `rays_of(pixels (N, 2), COLMAP convention)` giving each sample's ray."""
    offsets = (np.arange(3) + 0.5) / 3
    u, v = np.meshgrid(np.arange(WIDTH, dtype=np.float64), np.arange(HEIGHT, dtype=np.float64))
    total = np.zeros((HEIGHT * WIDTH, 3))
    for du in offsets:
        for dv in offsets:
            total += texture(rays_of(np.stack([u.ravel() + du, v.ravel() + dv], 1)))
    return np.rint(np.clip(total / 9, 0, 1) * 255).reshape(HEIGHT, WIDTH, 3).astype(np.uint8)


def render_distorted(model: str, params: tuple[float, ...]) -> np.ndarray:
    camera = pycolmap.Camera(model=model, width=WIDTH, height=HEIGHT, params=list(params))
    return render(lambda pixels: np.asarray(camera.cam_from_img(pixels)))


def render_pinhole(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return render(lambda pixels: (pixels - [cx, cy]) / [fx, fy])


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    # one pixel of border left out: there bilinear sampling meets the image's edge
    error = (a[1:-1, 1:-1].astype(np.float64) - b[1:-1, 1:-1]) / 255.0
    return float(-10 * np.log10(np.mean(error ** 2)))


def write_colmap(scene, model: str, params: tuple[float, ...], image: np.ndarray, binary: bool) -> None:
    """A COLMAP capture of one image: text written here, binary through pycolmap."""
    text = scene / "text"
    text.mkdir(parents=True)
    (text / "cameras.txt").write_text(f"1 {model} {WIDTH} {HEIGHT} {' '.join(f'{v:.17g}' for v in params)}\n")
    (text / "images.txt").write_text("1 1 0 0 0 0 0 0 1 view.png\n\n")
    (text / "points3D.txt").write_text("1 0 0 1 128 128 128 0\n")
    model_dir = scene / "sparse" / "0"
    model_dir.mkdir(parents=True)
    reconstruction = pycolmap.Reconstruction(str(text))
    reconstruction.write_binary(str(model_dir)) if binary else reconstruction.write_text(str(model_dir))
    (scene / "images").mkdir()
    Image.fromarray(image).save(scene / "images" / "view.png")


def write_transforms(scene, model: str, image: np.ndarray) -> None:
    (scene / "images").mkdir(parents=True)
    Image.fromarray(image).save(scene / "images" / "view.png")
    frame = {"file_path": "images/view.png", "transform_matrix": np.eye(4).tolist()}
    (scene / "transforms.json").write_text(json.dumps({**TRANSFORMS[model](LENSES_OF_TRANSFORMS[model]), "w": WIDTH,
                                                       "h": HEIGHT, "frames": [frame]}))


CAPTURES = [(model, "colmap-text") for model in LENSES] + [(model, "colmap-binary") for model in LENSES] + \
    [(model, "transforms.json") for model in TRANSFORMS]


@pytest.mark.parametrize(("model", "layout"), CAPTURES, ids=[f"{m}-{f}" for m, f in CAPTURES])
def test_a_distorted_capture_loads_as_its_pinhole_view(model, layout, tmp_path):
    params = (LENSES_OF_TRANSFORMS if layout == "transforms.json" else LENSES)[model]
    distorted = render_distorted(model, params)
    if layout == "transforms.json":
        write_transforms(tmp_path, model, distorted)
    else:
        write_colmap(tmp_path, model, LENSES[model], distorted, binary=layout == "colmap-binary")
    scene = load_scene(tmp_path)
    frame = scene.frames[0]
    assert frame.lens is not None and frame.lens.model == model
    camera = frame.camera
    assert (camera.width, camera.height) == (WIDTH, HEIGHT)
    reference = render_pinhole(camera.fx, camera.fy, camera.cx, camera.cy)
    undistorted = scene.load_image(frame)
    agreement, raw = psnr(undistorted, reference), psnr(distorted, reference)
    print(f"{model} {layout}: undistorted {agreement:.1f} dB, raw {raw:.1f} dB")
    assert agreement >= AGREEMENT_DB and agreement >= raw + MARGIN_DB, (agreement, raw)


@pytest.mark.parametrize("model", list(LENSES))
def test_the_pinhole_camera_sees_only_captured_pixels(model):
    lens = Lens.checked(model, WIDTH, HEIGHT, LENSES[model], model)
    map_xy, _ = _tables(lens)  # integer parts of the captured pixel each pinhole pixel reads
    assert map_xy[..., 0].min() >= -1 and map_xy[..., 0].max() <= WIDTH - 1
    assert map_xy[..., 1].min() >= -1 and map_xy[..., 1].max() <= HEIGHT - 1
    fx, fy, cx, cy = lens.pinhole()
    rays = np.array([[(0.5 - cx) / fx, (0.5 - cy) / fy, 1.0], [(WIDTH - 0.5 - cx) / fx, (HEIGHT - 0.5 - cy) / fy, 1.0]])
    corners = np.asarray(lens.camera().img_from_cam(rays))
    assert (corners >= 0).all() and (corners[:, 0] <= WIDTH).all() and (corners[:, 1] <= HEIGHT).all()
    # ... and the largest such view: its border touches the captured image's border on some side
    u, v = np.meshgrid(np.arange(WIDTH) + 0.5, np.arange(HEIGHT) + 0.5)
    grid = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1).reshape(-1, 3)
    source = np.asarray(lens.camera().img_from_cam(grid))
    assert min(source[:, 0].min(), WIDTH - source[:, 0].max(), source[:, 1].min(), HEIGHT - source[:, 1].max()) < 1.0


def test_a_lens_without_distortion_keeps_its_camera_and_pixels(tmp_path):
    params = (FOCAL, 81.0, 48.0, 36.0, 0.0, 0.0, 0.0, 0.0)
    assert Lens.checked("OPENCV", WIDTH, HEIGHT, params, "test").pinhole() == params[:4]
    image = render_pinhole(*params[:4])
    write_colmap(tmp_path, "OPENCV", params, image, binary=False)
    scene = load_scene(tmp_path)
    frame = scene.frames[0]
    assert frame.lens is None and (frame.camera.fx, frame.camera.fy, frame.camera.cx, frame.camera.cy) == params[:4]
    assert np.array_equal(scene.load_image(frame), image)


def test_a_distortion_that_cannot_be_inverted_is_bad_input(tmp_path, capsys):
    from openhype.cli import main

    write_colmap(tmp_path, "SIMPLE_RADIAL", (FOCAL, 48.0, 36.0, -0.5), render_pinhole(FOCAL, FOCAL, 48, 36), False)
    assert main(["scene-info", str(tmp_path)]) == 2
    message = capsys.readouterr().err.strip()
    assert len(message.splitlines()) == 1 and "sparse/0: image view.png: SIMPLE_RADIAL camera" in message
    assert "cannot be inverted at the image border" in message
