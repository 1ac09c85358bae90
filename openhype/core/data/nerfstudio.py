"""Loader for nerfstudio / instant-ngp `transforms.json`.

Convention (as nerfstudio's dataparser reads the file): intrinsics `fl_x, fl_y, cx, cy, w, h` at the
top level or per frame (a frame's value wins); `transform_matrix` is an OpenGL camera-to-world;
`file_path` is relative to the file's folder. The split comes from `train_filenames` and
`test_filenames` (else `val_filenames`); frames listed in neither are left out. Without those lists
nerfstudio's default applies: ceil(90 %) of the frames, evenly spaced, train, the rest test.
Lens distortion (`openhype.core.data.lens`): `camera_model` OPENCV, PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL,
RADIAL or none (instant-ngp) is OpenCV's radial-tangential k1 k2 p1 p2 (COLMAP OPENCV), with k3 COLMAP's
FULL_OPENCV; a non-zero k4 is refused there (nerfstudio's rays read it as an r^8 term, OpenCV as a rational
one). OPENCV_FISHEYE is k1..k4 (COLMAP OPENCV_FISHEYE). Frames listed without an image are skipped with a
note naming how many and the first few, as instant-ngp's shipped captures expect (the fox lists 67 frames
for 50 images); none left is an error. The default split is taken over the frames that remain.
`downscale_factor` N reads `images_N/<file name>` beside the file (nerfstudio's folders of images downscaled
N times), or without that folder resizes each image on read; the intrinsics divided by N.
An optional `ply_file_path` gives points with colours. `read_dataparser_transforms` reads the
`dataparser_transforms.json` a trained nerfstudio model keeps beside its config.yml.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData

from openhype.core.data.frame import Frame
from openhype.core.data.images import check_image, downscaled_folder
from openhype.core.data.lens import Lens
from openhype.core.data.poses import check_rigid, opengl_to_opencv
from openhype.core.errors import InputError
from representations.base import Camera

INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
PERSPECTIVE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "OPENCV", "SIMPLE_RADIAL", "RADIAL")  # nerfstudio's perspective
FISHEYE_MODEL = "OPENCV_FISHEYE"
MISSING_NAMED = 3  # missing frames named in the note
TRAIN_FRACTION = 0.9  # nerfstudio's default train_split_fraction


def read_json(path: Path) -> dict:
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: the top level must be an object")
    return data


def read_dataparser_transforms(path: Path) -> tuple[np.ndarray, float]:
    """nerfstudio's `dataparser_transforms.json`: the map from the capture's frame (transforms.json) to the
    frame its model was trained and exported in, x -> scale (R x + t). Returns ((4, 4) [R | t], scale)."""
    data = read_json(Path(path))
    for key in ("transform", "scale"):
        if key not in data:
            raise InputError(f"{path}: no {key!r} (a nerfstudio dataparser_transforms.json holds 'transform' "
                             "and 'scale')")
    transform = check_rigid(data["transform"], f"{path}: transform")
    scale = data["scale"]
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
        raise InputError(f"{path}: scale must be a positive number, got {scale!r}")
    return transform, float(scale)


def _number(value, key: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: {key!r} must be a number, got {value!r}")
    return float(value)


def _lens(meta: dict, frame: dict, model: str, where: str) -> Lens:
    """The frame's lens as a COLMAP camera model (a frame's value wins over the top level's)."""
    values = {}
    for key in INTRINSIC_KEYS:
        value = frame.get(key, meta.get(key))
        if value is None:
            raise InputError(f"{where}: no intrinsics {key!r} (needed at the top level or in the frame)")
        values[key] = _number(value, f"intrinsics {key}", where)
    k1, k2, k3, k4, p1, p2 = (_number(frame.get(key, meta.get(key, 0.0)), f"distortion {key}", where)
                              for key in DISTORTION_KEYS)
    if values["fl_x"] <= 0 or values["fl_y"] <= 0:
        raise InputError(f"{where}: focal lengths must be positive")
    if values["w"] != int(values["w"]) or values["h"] != int(values["h"]) or values["w"] < 1 or values["h"] < 1:
        raise InputError(f"{where}: w and h must be positive integers")
    intrinsics = (values["fl_x"], values["fl_y"], values["cx"], values["cy"])
    width, height = int(values["w"]), int(values["h"])
    if model == FISHEYE_MODEL:
        if p1 or p2:
            raise InputError(f"{where}: an OPENCV_FISHEYE camera has no tangential distortion, got p1={p1}, p2={p2}")
        return Lens.checked(FISHEYE_MODEL, width, height, (*intrinsics, k1, k2, k3, k4), where)
    if k4:
        raise InputError(f"{where}: distortion k4={k4} of a {model} camera is not supported (nerfstudio reads it as "
                         "an r^8 term, OpenCV as a rational one); give k1 k2 k3 p1 p2, or camera_model OPENCV_FISHEYE")
    if k3:
        return Lens.checked("FULL_OPENCV", width, height, (*intrinsics, k1, k2, p1, p2, k3, 0.0, 0.0, 0.0), where)
    return Lens.checked("OPENCV", width, height, (*intrinsics, k1, k2, p1, p2), where)


def _default_split(count: int) -> list[str]:
    """nerfstudio's fraction split: evenly spaced training indices, the rest for evaluation."""
    train = set(np.linspace(0, count - 1, math.ceil(count * TRAIN_FRACTION)).astype(int).tolist())
    return ["train" if i in train else "test" for i in range(count)]


def _file_list(meta: dict, key: str, path: Path) -> set[str] | None:
    if key not in meta:
        return None
    value = meta[key]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise InputError(f"{path}: {key} must be a list of file paths")
    return {os.path.normpath(v) for v in value}


def _split_of(meta: dict, file_paths: list[str], path: Path, listed: list[str]) -> list[str | None]:
    """The split of each of `file_paths` (those of `listed` that have an image)."""
    train = _file_list(meta, "train_filenames", path)
    test = _file_list(meta, "test_filenames", path)
    if test is None:
        test = _file_list(meta, "val_filenames", path)
    if train is None and test is None:
        return list(_default_split(len(file_paths)))
    train, test = train or set(), test or set()
    unknown = sorted((train | test) - {os.path.normpath(p) for p in listed})
    if unknown:
        raise InputError(f"{path}: {unknown[0]} is listed in a split but no frame has that file_path"
                         + (f" ({len(unknown) - 1} more)" if len(unknown) > 1 else ""))
    splits: list[str | None] = []
    for file_path in file_paths:
        normalised = os.path.normpath(file_path)
        if normalised in train and normalised in test:
            raise InputError(f"{path}: {file_path} is listed for both training and testing")
        splits.append("train" if normalised in train else "test" if normalised in test else None)
    return splits


def read_ply_points(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices `(N, 3)` float32 and, if present, uchar colours as `(N, 3)` float32 in [0, 1]."""
    if not path.is_file():
        raise InputError(f"{path}: point file not found")
    try:
        vertex = PlyData.read(str(path))["vertex"]
        points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float32)
        names = vertex.data.dtype.names
        colors = None
        if all(c in names for c in ("red", "green", "blue")):
            colors = np.stack([vertex["red"], vertex["green"], vertex["blue"]], axis=1).astype(np.float32) / 255.0
    except Exception as error:  # plyfile raises many types on a broken file
        raise InputError(f"{path}: not a readable PLY point file ({error})") from None
    return points, colors


def image_path_of(path: Path, file_path: str, downscale_factor: int) -> Path:
    """Where the image of `file_path` is read: beside the file, or nerfstudio's `images_N/<name>` when that
    folder exists (without it, the image beside the file is resized on read)."""
    folder = downscaled_folder(path.parent, downscale_factor)
    return path.parent / file_path if folder is None else folder / Path(file_path).name


def _skip_missing(path: Path, file_paths: list[str], downscale_factor: int, skip: bool
                  ) -> tuple[list[int], list[str]]:
    """Indices of the frames whose image exists and the file paths of the others, which are skipped with a
    note, or refused."""
    exists = [image_path_of(path, p, downscale_factor).is_file() for p in file_paths]
    present = [i for i, found in enumerate(exists) if found]
    missing = [p for p, found in zip(file_paths, exists) if not found]
    if missing and (not skip or not present):
        first = image_path_of(path, missing[0], downscale_factor)
        more = f" ({len(missing) - 1} more listed frames have none)" if len(missing) > 1 else ""
        raise InputError(f"{first}: image file not found (frame {file_paths.index(missing[0])}){more}")
    if missing:
        named = ", ".join(missing[:MISSING_NAMED]) + (", ..." if len(missing) > MISSING_NAMED else "")
        print(f"note: {path}: {len(missing)} of {len(file_paths)} listed frames have no image and are skipped "
              f"({named})", file=sys.stderr)
    return present, missing


def load_transforms(path: Path, check_images: bool = True, downscale_factor: int = 1, skip_missing: bool = True
                    ) -> tuple[list[Frame], np.ndarray | None, np.ndarray | None, list[str]]:
    """Frames, optional points/colours and the file paths of the frames skipped for want of an image, of the
    nerfstudio file at `path`. With `skip_missing` False a frame without its image is an error."""
    meta = read_json(path)
    raw_frames = meta.get("frames")
    if not isinstance(raw_frames, list) or not raw_frames:
        raise InputError(f"{path}: 'frames' must be a non-empty list")
    model = meta.get("camera_model", "OPENCV")
    if model not in (*PERSPECTIVE_MODELS, FISHEYE_MODEL):
        raise InputError(f"{path}: camera_model {model!r} is not supported (supported: "
                         f"{', '.join((*PERSPECTIVE_MODELS, FISHEYE_MODEL))})")
    resized = downscale_factor > 1 and downscaled_folder(path.parent, downscale_factor) is None
    listed = []
    for index, raw in enumerate(raw_frames):
        if not isinstance(raw, dict) or not isinstance(raw.get("file_path"), str):
            raise InputError(f"{path}: frame {index} has no 'file_path'")
        listed.append(raw["file_path"])
    present, missing = _skip_missing(path, listed, downscale_factor, skip_missing)
    file_paths = [listed[i] for i in present]
    stems = [Path(p).stem for p in file_paths]
    unique_stems = len(set(stems)) == len(stems)
    splits = _split_of(meta, file_paths, path, listed)
    frames, left_out = [], 0
    for position, (index, file_path, split) in enumerate(zip(present, file_paths, splits)):
        if split is None:  # nerfstudio leaves it out too
            left_out += 1
            continue
        raw = raw_frames[index]
        where = f"{path}: frame {index} ({file_path})"
        lens = stored = _lens(meta, raw, model, where)
        if downscale_factor > 1:
            lens = lens.scaled(downscale_factor)
        if "transform_matrix" not in raw:
            raise InputError(f"{where}: no 'transform_matrix'")
        c2w = opengl_to_opencv(check_rigid(raw["transform_matrix"], where))
        image_path = image_path_of(path, file_path, downscale_factor)
        resized_from = (stored.width, stored.height) if resized else None
        if check_images:
            check_image(image_path, *(resized_from or (lens.width, lens.height)))
        name = stems[position] if unique_stems else \
            os.path.splitext(os.path.normpath(file_path))[0].replace(os.sep, "_")
        camera = Camera(*lens.pinhole(), lens.width, lens.height, torch.as_tensor(c2w, dtype=torch.float32))
        frames.append(Frame(name, image_path, camera, split, lens if lens.distorted else None, resized_from))
    if not frames:
        raise InputError(f"{path}: no frame is listed in train_filenames or test_filenames")
    if left_out:
        print(f"note: {path}: {left_out} frame(s) in neither train_filenames nor test_filenames are left out",
              file=sys.stderr)
    points = colors = None
    if "ply_file_path" in meta:
        if not isinstance(meta["ply_file_path"], str):
            raise InputError(f"{path}: ply_file_path must be a path")
        points, colors = read_ply_points(path.parent / meta["ply_file_path"])
    return frames, points, colors, missing
