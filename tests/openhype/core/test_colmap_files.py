"""COLMAP model files are checked before pycolmap reads them: truncated or corrupt binaries and text files
give one message naming the file, exit 2, in bounded memory and time."""

import os
import shutil
import subprocess
import sys

import pycolmap
import pytest

from openhype.cli import main
from openhype.core.data.colmap_files import check_model_files
from openhype.core.errors import InputError


@pytest.fixture(scope="module")
def binary_scene(tiny_scene, tmp_path_factory):
    """The tiny scene as images + a binary COLMAP model in sparse/0."""
    scene = tmp_path_factory.mktemp("colmap") / "scene"
    (scene / "sparse" / "0").mkdir(parents=True)
    shutil.copytree(tiny_scene / "images", scene / "images")
    pycolmap.Reconstruction(str(tiny_scene / "sparse" / "0")).write_binary(str(scene / "sparse" / "0"))
    return scene


def copy_with(scene, tmp_path, name, cut=None, data=None):
    copy = tmp_path / "scene"
    shutil.copytree(scene, copy)
    path = copy / "sparse" / "0" / name
    content = path.read_bytes()
    path.write_bytes(data if data is not None else content[: int(len(content) * cut)])
    return copy


def test_a_valid_model_passes(binary_scene, tiny_scene):
    check_model_files(binary_scene / "sparse" / "0")
    check_model_files(tiny_scene / "sparse" / "0")  # the text model synth writes


@pytest.mark.parametrize("name, cut", [("points3D.bin", 1 / 3), ("points3D.bin", 0.999), ("images.bin", 0.5),
                                       ("images.bin", 0.02), ("cameras.bin", 0.5), ("cameras.bin", 0.0)])
def test_truncated_binaries_name_the_file(binary_scene, tmp_path, name, cut):
    copy = copy_with(binary_scene, tmp_path, name, cut=cut)
    with pytest.raises(InputError, match=name.replace(".", r"\.")):
        check_model_files(copy / "sparse" / "0")


def test_a_huge_declared_count_is_refused_without_allocating(binary_scene, tmp_path):
    data = (binary_scene / "sparse" / "0" / "points3D.bin").read_bytes()
    copy = copy_with(binary_scene, tmp_path, "points3D.bin", data=(2**40).to_bytes(8, "little") + data[8:])
    with pytest.raises(InputError, match="declares 1099511627776 points"):
        check_model_files(copy / "sparse" / "0")


def test_trailing_bytes_and_unknown_camera_models_are_refused(binary_scene, tmp_path):
    data = (binary_scene / "sparse" / "0" / "cameras.bin").read_bytes()
    copy = copy_with(binary_scene, tmp_path, "cameras.bin", data=data + b"\0")
    with pytest.raises(InputError, match="bytes after its last record"):
        check_model_files(copy / "sparse" / "0")
    broken = data[:12] + (99).to_bytes(4, "little") + data[16:]
    (copy / "sparse" / "0" / "cameras.bin").write_bytes(broken)
    with pytest.raises(InputError, match="unknown model id 99"):
        check_model_files(copy / "sparse" / "0")


@pytest.mark.parametrize("name, cut, message", [("cameras.txt", 0.9, "cameras.txt"),
                                                ("images.txt", 0.5, "images.txt"),
                                                ("points3D.txt", 0.5, "points3D.txt")])
def test_truncated_text_files_name_the_file(tiny_scene, tmp_path, name, cut, message):
    copy = copy_with(tiny_scene, tmp_path, name, cut=cut)
    with pytest.raises(InputError, match=message):
        check_model_files(copy / "sparse" / "0")


def test_the_cli_answers_in_bounded_memory(binary_scene, tmp_path, capsys):
    copy = copy_with(binary_scene, tmp_path, "points3D.bin", cut=1 / 3)
    command = [sys.executable, "-m", "openhype.cli", "scene-info", str(copy / "sparse" / "0")]
    # this child's own peak (wait4), not RUSAGE_CHILDREN's, which is the largest of every child the tests ran
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    stderr = child.stderr.read()
    _, status, usage = os.wait4(child.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 2 and "points3D.bin" in stderr
    assert "Traceback" not in stderr and stderr.count("\n") == 1
    assert usage.ru_maxrss < 3 * 1024 * 1024  # KiB: under 3 GB resident
    assert main(["scene-info", str(copy)]) == 2
