"""Structural checks of a COLMAP model's files before pycolmap reads them.

Convention: COLMAP's binary files declare counts before their records (cameras.bin: number of cameras;
images.bin: number of images, and per image its number of 2D points; points3D.bin: number of points, and
per point its track length). pycolmap reserves memory for a declared count before reading, so a truncated
or corrupt file can make it allocate gigabytes (a points3D.bin cut to a third asked for ~17.5 GB) or fail
with an internal message naming the folder. Here every count is checked against the bytes that remain,
record by record, without allocating by a declared count, and the file must end exactly after its last
record. Text files are checked line by line (token counts and numbers). Any problem is an `InputError`
naming the file, the record and what is wrong.
"""

from __future__ import annotations

import struct
from pathlib import Path

from openhype.core.errors import InputError

# COLMAP camera model id -> (name, number of parameters)
CAMERA_MODELS = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5), 4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5), 8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12), 11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}
PARAMETERS_BY_NAME = {name: count for name, count in CAMERA_MODELS.values()}
MAX_NAME_BYTES = 4096


class _Reader:
    """Little-endian reads from a file's bytes with the position and the file named in errors."""

    def __init__(self, path: Path):
        self.path = path
        self.data = memoryview(path.read_bytes())
        self.offset = 0

    def fail(self, what: str) -> InputError:
        return InputError(f"{self.path}: {what} (at byte {self.offset} of {len(self.data)}); the file is "
                          "truncated or not a COLMAP model file")

    def take(self, fmt: str, what: str) -> tuple:
        size = struct.calcsize(fmt)
        if self.offset + size > len(self.data):
            raise self.fail(f"ends inside {what}")
        values = struct.unpack_from(fmt, self.data, self.offset)
        self.offset += size
        return values

    def skip(self, count: int, record_size: int, what: str) -> None:
        if count < 0 or self.offset + count * record_size > len(self.data):
            raise self.fail(f"declares {count} {what}, more than the file holds")
        self.offset += count * record_size

    def count(self, what: str, record_size: int) -> int:
        (value,) = self.take("<Q", f"the number of {what}")
        if value * record_size > len(self.data) - self.offset:
            raise self.fail(f"declares {value} {what}, more than the file holds")
        return value

    def name(self, what: str) -> str:
        end = self.data.obj.find(b"\0", self.offset, min(len(self.data), self.offset + MAX_NAME_BYTES))
        if end < 0:
            raise self.fail(f"ends inside {what}")
        text = bytes(self.data[self.offset:end]).decode("utf-8", errors="replace")
        self.offset = end + 1
        return text

    def done(self) -> None:
        if self.offset != len(self.data):
            raise self.fail("has bytes after its last record")


def check_cameras_bin(path: Path) -> set[int]:
    """The camera ids of a valid cameras.bin."""
    reader = _Reader(path)
    ids = set()
    for index in range(reader.count("cameras", 24 + 3 * 8)):  # the smallest camera record
        camera_id, model_id, width, height = reader.take("<iiQQ", f"camera {index}")
        if model_id not in CAMERA_MODELS:
            raise reader.fail(f"camera {camera_id} has unknown model id {model_id}")
        if width == 0 or height == 0:
            raise reader.fail(f"camera {camera_id} has size {width}x{height}")
        reader.skip(CAMERA_MODELS[model_id][1], 8, f"parameters of camera {camera_id}")
        ids.add(camera_id)
    reader.done()
    return ids


def check_images_bin(path: Path, camera_ids: set[int] | None) -> None:
    reader = _Reader(path)
    for index in range(reader.count("images", 64 + 1 + 8)):  # pose, an empty name, no 2D points
        image_id, *_, camera_id = reader.take("<i7di", f"image {index}")
        reader.name(f"the name of image {image_id}")
        if camera_ids is not None and camera_id not in camera_ids:
            raise reader.fail(f"image {image_id} refers to camera {camera_id}, which cameras.bin lacks")
        reader.skip(reader.count(f"2D points of image {image_id}", 24), 24, f"2D points of image {image_id}")
    reader.done()


def check_points_bin(path: Path) -> None:
    reader = _Reader(path)
    for index in range(reader.count("points", 43 + 8)):  # a point with an empty track
        point_id, *_ = reader.take("<Q3d3Bd", f"point {index}")
        reader.skip(reader.count(f"track entries of point {point_id}", 8), 8, f"track of point {point_id}")
    reader.done()


def _text_lines(path: Path) -> list[tuple[int, list[str]]]:
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    return [(number, line.split()) for number, line in enumerate(text.splitlines(), start=1)
            if line.strip() and not line.lstrip().startswith("#")]


def _numbers(path: Path, number: int, tokens: list[str], kinds: str) -> None:
    """Check `tokens` against `kinds`: i an integer, f a number, s anything."""
    for token, kind in zip(tokens, kinds):
        if kind == "s":
            continue
        try:
            int(token) if kind == "i" else float(token)
        except ValueError:
            raise InputError(f"{path}: line {number}: {token!r} is not {'an integer' if kind == 'i' else 'a number'}")\
                from None


def check_cameras_txt(path: Path) -> set[int]:
    ids = set()
    for number, tokens in _text_lines(path):
        if len(tokens) < 4 or tokens[1] not in PARAMETERS_BY_NAME:
            raise InputError(f"{path}: line {number}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS... with a known "
                             "model")
        expected = 4 + PARAMETERS_BY_NAME[tokens[1]]
        if len(tokens) != expected:
            raise InputError(f"{path}: line {number}: a {tokens[1]} camera needs {expected} values, got {len(tokens)}")
        _numbers(path, number, tokens, "isii" + "f" * (expected - 4))
        ids.add(int(tokens[0]))
    return ids


def check_images_txt(path: Path, camera_ids: set[int] | None) -> None:
    # images.txt alternates an image line and its 2D-point line; the point line may be empty, so the
    # blank-line filter of _text_lines cannot be used here.
    try:
        lines = path.read_bytes().decode("utf-8").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    body = [(number, line) for number, line in enumerate(lines, start=1) if not line.startswith("#")]
    for position in range(0, len(body), 2):
        number, line = body[position]
        tokens = line.split()
        if not tokens and position == len(body) - 1:
            break  # a trailing empty line
        if len(tokens) < 10:
            raise InputError(f"{path}: line {number}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        _numbers(path, number, tokens, "i" + "f" * 7 + "i")
        if camera_ids is not None and int(tokens[8]) not in camera_ids:
            raise InputError(f"{path}: line {number}: camera {tokens[8]} is not in cameras.txt")
        if position + 1 >= len(body):
            raise InputError(f"{path}: line {number}: the image has no line of 2D points (truncated file?)")
        points_number, points_line = body[position + 1]
        points = points_line.split()
        if len(points) % 3:
            raise InputError(f"{path}: line {points_number}: 2D points come in triples X Y POINT3D_ID")
        _numbers(path, points_number, points, "ffi" * (len(points) // 3))


def check_points_txt(path: Path) -> None:
    for number, tokens in _text_lines(path):
        if len(tokens) < 8 or (len(tokens) - 8) % 2:
            raise InputError(f"{path}: line {number}: expected POINT3D_ID X Y Z R G B ERROR TRACK[]")
        _numbers(path, number, tokens, "ifffiiif" + "i" * (len(tokens) - 8))


def check_model_files(model: Path) -> None:
    """Check the cameras, images and points files of the COLMAP model in `model` (binary preferred, as
    pycolmap reads them)."""
    camera_ids = None
    if (model / "cameras.bin").is_file():
        camera_ids = check_cameras_bin(model / "cameras.bin")
    elif (model / "cameras.txt").is_file():
        camera_ids = check_cameras_txt(model / "cameras.txt")
    if (model / "images.bin").is_file():
        check_images_bin(model / "images.bin", camera_ids)
    elif (model / "images.txt").is_file():
        check_images_txt(model / "images.txt", camera_ids)
    if (model / "points3D.bin").is_file():
        check_points_bin(model / "points3D.bin")
    elif (model / "points3D.txt").is_file():
        check_points_txt(model / "points3D.txt")
