"""Scene loaders: nerfstudio, COLMAP (text and binary), synthetic; bad input through the CLI."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from PIL import Image

from openhype.cli import main
from openhype.core.data import load_scene
from openhype.core.data.nerfstudio import _default_split
from openhype.core.errors import InputError


@pytest.fixture(scope="module")
def source(generated_scene) -> Path:
    """The folder of a synthetic scene of 6 train and 3 test views, 64x48 (read only: tests change a `copy`)."""
    return generated_scene(seed=1, train_views=6, test_views=3, width=64, height=48, surface_points=1500).root


@pytest.fixture
def copy(source, tmp_path) -> Path:
    target = tmp_path / "scene"
    shutil.copytree(source, target)
    return target


def _edit_transforms(scene: Path, edit) -> None:
    path = scene / "transforms.json"
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))


def _scene_info_fails(scene: Path, tmp_path: Path, capsys, names: str) -> str:
    out = tmp_path / "summary.json"
    assert main(["scene-info", str(scene), "--out", str(out)]) == 2
    message = capsys.readouterr().err.strip()
    assert len(message.splitlines()) == 1 and names in message, message
    assert not out.exists() and not list(tmp_path.glob(".summary*"))
    return message


def test_scene_info_succeeds_on_a_good_scene(source, tmp_path, capsys):
    out = tmp_path / "summary.json"
    assert main(["scene-info", str(source), "--out", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["source"] == "synthetic" and summary["frames"] == {"train": 6, "test": 3}
    assert "legs of the red chair" in summary["parts"]


def test_missing_image(copy, tmp_path, capsys):
    (copy / "images" / "frame_00002.png").unlink()
    message = _scene_info_fails(copy, tmp_path, capsys, "frame_00002.png")
    assert "not found" in message


def test_truncated_png(copy, tmp_path, capsys):
    path = copy / "images" / "frame_00004.png"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    _scene_info_fails(copy, tmp_path, capsys, "frame_00004.png")


def test_truncated_jpeg_is_caught_when_the_scene_loads(copy, tmp_path, capsys):
    # JPEG has no checksums to verify: only a full decode finds the missing end
    png = copy / "images" / "frame_00003.png"
    from PIL import Image

    jpeg = copy / "images" / "frame_00003.jpg"
    Image.open(png).convert("RGB").save(jpeg, quality=95)
    data = jpeg.read_bytes()
    jpeg.write_bytes(data[: len(data) // 2])
    def to_jpeg(meta):
        for key in ("frames", "train_filenames", "val_filenames", "test_filenames"):
            for index, entry in enumerate(meta.get(key, [])):
                if key == "frames" and entry["file_path"] == "images/frame_00003.png":
                    entry["file_path"] = "images/frame_00003.jpg"
                elif entry == "images/frame_00003.png":
                    meta[key][index] = "images/frame_00003.jpg"

    _edit_transforms(copy, to_jpeg)
    message = _scene_info_fails(copy, tmp_path, capsys, "frame_00003.jpg")
    assert "truncated" in message


def test_a_split_naming_no_frame_and_a_missing_image_of_a_synthetic_scene_are_errors(copy, tmp_path, capsys):
    _edit_transforms(copy, lambda meta: meta["train_filenames"].append("images/typo.png"))
    assert "images/typo.png" in _scene_info_fails(copy, tmp_path, capsys, "transforms.json")
    _edit_transforms(copy, lambda meta: meta["train_filenames"].remove("images/typo.png")
                     or meta["train_filenames"].remove("images/frame_00001.png"))
    (copy / "images" / "frame_00001.png").unlink()
    assert "not found" in _scene_info_fails(copy, tmp_path, capsys, "frame_00001.png")


def test_transforms_without_intrinsics(copy, tmp_path, capsys):
    _edit_transforms(copy, lambda meta: meta.pop("fl_x"))
    message = _scene_info_fails(copy, tmp_path, capsys, "transforms.json")
    assert "fl_x" in message


def test_non_rigid_pose(copy, tmp_path, capsys):
    def stretch(meta):
        matrix = np.asarray(meta["frames"][3]["transform_matrix"])
        matrix[:3, 0] *= 1.5
        meta["frames"][3]["transform_matrix"] = matrix.tolist()

    _edit_transforms(copy, stretch)
    message = _scene_info_fails(copy, tmp_path, capsys, "transforms.json")
    assert "frame 3" in message and "rigid" in message


def test_empty_colmap_folder(tmp_path, capsys):
    scene = tmp_path / "capture"
    (scene / "sparse" / "0").mkdir(parents=True)
    (scene / "images").mkdir()
    message = _scene_info_fails(scene, tmp_path, capsys, str(scene / "sparse" / "0"))
    assert "empty COLMAP folder" in message


def test_exit_code_through_the_console_script(copy, tmp_path):
    (copy / "images" / "frame_00001.png").unlink()
    out = tmp_path / "summary.json"
    result = subprocess.run([sys.executable, "-m", "openhype.cli", "scene-info", str(copy), "--out", str(out)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "frame_00001.png" in result.stderr and "Traceback" not in result.stderr
    assert not out.exists()


def test_colmap_binary_model_matches_transforms(source, tmp_path):
    scene = tmp_path / "binary"
    shutil.copytree(source / "images", scene / "images")
    (scene / "sparse" / "0").mkdir(parents=True)
    pycolmap.Reconstruction(str(source / "sparse" / "0")).write_binary(str(scene / "sparse" / "0"))
    assert (scene / "sparse" / "0" / "cameras.bin").is_file()
    binary = load_scene(scene)
    reference = load_scene(source / "transforms.json")
    assert binary.source == "colmap" and reference.source == "nerfstudio"
    for frame in reference.frames:
        other = binary.frame(frame.name)
        assert (frame.camera.camera_to_world - other.camera.camera_to_world).abs().max().item() < 1e-5
        assert abs(frame.camera.fx - other.camera.fx) < 1e-5
    # COLMAP has no split: the every-8th hold-out by name.
    assert [f.name for f in binary.split("test")] == ["frame_00000", "frame_00008"]
    assert binary.points.shape == reference.points.shape


def test_nerfstudio_default_split_and_per_frame_intrinsics(copy):
    def edit(meta):
        for key in ("train_filenames", "val_filenames", "test_filenames"):
            meta.pop(key)
        meta["frames"][0]["fl_x"] = 60.0

    _edit_transforms(copy, edit)
    (copy / "scene.json").unlink()  # now a plain nerfstudio folder
    scene = load_scene(copy)
    assert scene.source == "nerfstudio" and scene.synthetic is None
    assert [f.split for f in scene.frames] == _default_split(9)
    assert scene.frames[0].camera.fx == 60.0 and scene.frames[1].camera.fx != 60.0
    assert _default_split(20).count("test") == 2 and _default_split(20)[0] == "train"


def test_opengl_poses_become_opencv(source):
    scene = load_scene(source)
    meta = json.loads((source / "transforms.json").read_text())
    gl = np.asarray(meta["frames"][0]["transform_matrix"])
    cv = scene.frames[0].camera.camera_to_world.numpy()
    assert np.allclose(cv[:3, 0], gl[:3, 0], atol=1e-6)
    assert np.allclose(cv[:3, 1:3], -gl[:3, 1:3], atol=1e-6)
    # Camera z (forward) points at the furniture, which stands near the room centre.
    centre = cv[:3, 3]
    assert np.dot(cv[:3, 2], np.array([0.0, 0.0, 0.6]) - centre) > 0


def test_image_size_mismatch_and_distortion(copy):
    Image.new("RGB", (32, 24)).save(copy / "images" / "frame_00005.png")
    with pytest.raises(InputError, match="frame_00005.png: image is 32x24"):
        load_scene(copy)
    scene = load_scene(copy, check_images=False)
    with pytest.raises(InputError, match="frame_00005.png"):
        scene.load_image(scene.frame("frame_00005"))
    _edit_transforms(copy, lambda meta: meta.update(k4=0.1))
    with pytest.raises(InputError, match="distortion k4=0.1 of a PINHOLE camera is not supported"):
        load_scene(copy, check_images=False)


def test_missing_scene_path(tmp_path):
    with pytest.raises(InputError, match="scene not found"):
        load_scene(tmp_path / "nowhere")
    with pytest.raises(InputError, match="no scene found"):
        load_scene(tmp_path)


def _plain_nerfstudio(copy: Path, edit=None) -> Path:
    """The synthetic copy as a plain nerfstudio capture (no scene.json), with `edit` applied to its transforms."""
    (copy / "scene.json").unlink()
    if edit is not None:
        _edit_transforms(copy, edit)
    return copy


def test_frames_without_an_image_are_skipped_with_a_note(copy, tmp_path, capsys):
    # as instant-ngp's fox ships: more frames listed than images, and no split lists
    _plain_nerfstudio(copy, lambda meta: [meta.pop(key) for key in ("train_filenames", "val_filenames",
                                                                     "test_filenames")])
    for name in ("frame_00001", "frame_00004", "frame_00005", "frame_00007"):
        (copy / "images" / f"{name}.png").unlink()
    out = tmp_path / "summary.json"
    assert main(["scene-info", str(copy), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "4 of 9 listed frames have no image and are skipped (images/frame_00001.png, images/frame_00004.png, " \
        "images/frame_00005.png, ...)" in captured.err
    assert "skipped: 4 listed frame(s) without an image" in captured.out
    summary = json.loads(out.read_text())
    assert summary["missing_frames"] == [f"images/frame_0000{i}.png" for i in (1, 4, 5, 7)]
    scene = load_scene(copy)
    assert [f.name for f in scene.frames] == ["frame_00000", "frame_00002", "frame_00003", "frame_00006",
                                              "frame_00008"]
    assert [f.split for f in scene.frames] == _default_split(5)  # the split of the frames that remain
    capsys.readouterr()
    out.unlink()
    for path in (copy / "images").glob("*.png"):
        path.unlink()
    message = _scene_info_fails(copy, tmp_path, capsys, "frame_00000.png")
    assert "image file not found" in message and "8 more listed frames have none" in message


def test_downscaled_image_folders(copy, tmp_path, capsys):
    _plain_nerfstudio(copy, lambda meta: meta.update(k1=-0.05, p1=0.001))
    resized = load_scene(copy, downscale_factor=2)  # no images_2 yet: each image resized on read
    frame = resized.frames[0]
    assert frame.image_path.parent.name == "images" and frame.resized_from == (64, 48)
    assert main(["scene-info", str(copy), "--downscale-factor", "2"]) == 0
    assert "(the images downscaled 2 times, resized on read: no images_2 folder)" in capsys.readouterr().out
    (copy / "images_2").mkdir()
    for path in (copy / "images").glob("*.png"):
        Image.open(path).resize((32, 24), Image.BOX).save(copy / "images_2" / path.name)
    full, half = load_scene(copy), load_scene(copy, downscale_factor=2)
    assert half.frames[0].image_path.parent.name == "images_2" and half.downscale_factor == 2
    assert half.frames[0].resized_from is None
    assert [getattr(half.frames[0].camera, k) for k in ("fx", "fy", "cx", "cy", "width", "height")] == \
        [getattr(frame.camera, k) for k in ("fx", "fy", "cx", "cy", "width", "height")]
    # the resize on read is the box average the folder holds (up to the rounding of a uint8)
    on_read, stored = resized.load_image(frame), half.load_image(half.frames[0])
    assert on_read.shape == stored.shape and np.abs(on_read.astype(int) - stored.astype(int)).max() <= 1
    lens, small = full.frames[0].lens, half.frames[0].lens
    assert (small.width, small.height) == (32, 24) and small.distortion == lens.distortion
    assert np.allclose(np.array(small.params[:4]) * 2, lens.params[:4])
    camera, half_camera = full.frames[0].camera, half.frames[0].camera
    assert abs(half_camera.fx * 2 - camera.fx) < 1e-6 * camera.fx and abs(half_camera.cx * 2 - camera.cx) < 1e-5
    assert half.load_image(half.frames[0]).shape == (24, 32, 3)
    assert main(["scene-info", str(copy), "--downscale-factor", "2"]) == 0
    assert "at 32x24 (the images downscaled 2 times)" in capsys.readouterr().out
    # COLMAP too: images_2 beside images
    colmap_scene = tmp_path / "colmap"
    shutil.copytree(copy / "images_2", colmap_scene / "images_2")
    shutil.copytree(copy / "images", colmap_scene / "images")
    shutil.copytree(copy / "sparse", colmap_scene / "sparse")
    assert load_scene(colmap_scene, downscale_factor=2).frames[0].camera.width == 32
    shutil.rmtree(colmap_scene / "images_2")
    colmap_resized = load_scene(colmap_scene, downscale_factor=2)
    assert colmap_resized.frames[0].camera.width == 32 and colmap_resized.frames[0].resized_from == (64, 48)
    assert colmap_resized.load_image(colmap_resized.frames[0]).shape == (24, 32, 3)
    # a run keeps the factor, so every stage after preprocess reads the same size; the preprocess key sees it
    from openhype.core.config import PreprocessConfig
    from openhype.core.run_store import RunStore
    from openhype.stages.preprocess import relevant_settings

    RunStore(tmp_path / "run").save_run_info(half)
    assert RunStore(tmp_path / "run").scene().frames[0].camera.width == 32
    assert relevant_settings(PreprocessConfig(downscale_factor=2)) != relevant_settings(PreprocessConfig())


def test_scene_info_prints_the_lens(copy, tmp_path, capsys):
    _plain_nerfstudio(copy, lambda meta: meta.update(camera_model="OPENCV_FISHEYE", k1=0.02, k2=0.01))
    out = tmp_path / "summary.json"
    assert main(["scene-info", str(copy), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "camera: OPENCV_FISHEYE k1=0.02 k2=0.01 k3=0 k4=0, undistorted into a pinhole camera fx" in printed
    assert "9 frame(s)" in printed
    lens = json.loads(out.read_text())["lenses"][0]
    assert lens["model"] == "OPENCV_FISHEYE" and lens["pinhole"]["width"] == 64 and lens["frames"] == 9


def test_bad_captures_are_one_line_and_exit_2(copy, tmp_path, capsys):
    _plain_nerfstudio(copy, lambda meta: meta.update(camera_model="EQUIRECTANGULAR"))
    assert "camera_model 'EQUIRECTANGULAR' is not supported" in _scene_info_fails(copy, tmp_path, capsys,
                                                                                   "transforms.json")
    _edit_transforms(copy, lambda meta: meta.update(camera_model="OPENCV_FISHEYE", p1=0.01))
    assert "no tangential distortion" in _scene_info_fails(copy, tmp_path, capsys, "transforms.json")
    # an image of another size than its (distorted) camera
    _edit_transforms(copy, lambda meta: meta.update(camera_model="OPENCV", p1=0.0, k1=0.05))
    Image.new("RGB", (48, 64)).save(copy / "images" / "frame_00003.png")
    assert "image is 48x64, its camera says 64x48" in _scene_info_fails(copy, tmp_path, capsys, "frame_00003.png")
    # a COLMAP camera model pycolmap knows but the project does not undistort
    scene = tmp_path / "colmap"
    shutil.copytree(copy / "sparse", scene / "sparse")
    shutil.copytree(copy / "images", scene / "images")
    cameras = scene / "sparse" / "0" / "cameras.txt"
    lines = cameras.read_text().splitlines()
    fx, fy, cx, cy = lines[-1].split()[4:]
    cameras.write_text("\n".join(lines[:-1] + [f"1 FOV 64 48 {fx} {fy} {cx} {cy} 0.1"]) + "\n")
    assert "camera model FOV is not supported" in _scene_info_fails(scene, tmp_path, capsys, "sparse/0")
