"""Loader for nerfstudio `transforms.json`.

Convention (as nerfstudio's dataparser reads the file): intrinsics `fl_x, fl_y, cx, cy, w, h` at the
top level or per frame (a frame's value wins); `transform_matrix` is an OpenGL camera-to-world;
`file_path` is relative to the file's folder. The split comes from `train_filenames` and
`test_filenames` (else `val_filenames`); frames listed in neither are left out. Without those lists
nerfstudio's default applies: ceil(90 %) of the frames, evenly spaced, train, the rest test.
Lens distortion is not modelled: non-zero distortion coefficients are an error (undistort first).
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
from openhype.core.data.images import check_image
from openhype.core.data.poses import check_rigid, opengl_to_opencv
from openhype.core.errors import InputError
from representations.base import Camera

INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
SUPPORTED_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "OPENCV", "SIMPLE_RADIAL", "RADIAL")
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


def _intrinsics(meta: dict, frame: dict, where: str) -> tuple[float, float, float, float, int, int]:
    values = {}
    for key in INTRINSIC_KEYS:
        value = frame.get(key, meta.get(key))
        if value is None:
            raise InputError(f"{where}: no intrinsics {key!r} (needed at the top level or in the frame)")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{where}: intrinsics {key!r} must be a number, got {value!r}")
        values[key] = value
    for key in DISTORTION_KEYS:
        value = frame.get(key, meta.get(key, 0.0))
        if not isinstance(value, (int, float)) or value != 0:
            raise InputError(f"{where}: distortion {key}={value!r} is not supported; undistort the images first")
    if values["fl_x"] <= 0 or values["fl_y"] <= 0:
        raise InputError(f"{where}: focal lengths must be positive")
    if values["w"] != int(values["w"]) or values["h"] != int(values["h"]) or values["w"] < 1 or values["h"] < 1:
        raise InputError(f"{where}: w and h must be positive integers")
    return (float(values["fl_x"]), float(values["fl_y"]), float(values["cx"]), float(values["cy"]),
            int(values["w"]), int(values["h"]))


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


def _split_of(meta: dict, file_paths: list[str], path: Path) -> list[str | None]:
    train = _file_list(meta, "train_filenames", path)
    test = _file_list(meta, "test_filenames", path)
    if test is None:
        test = _file_list(meta, "val_filenames", path)
    if train is None and test is None:
        return list(_default_split(len(file_paths)))
    train, test = train or set(), test or set()
    listed = {os.path.normpath(p) for p in file_paths}
    unknown = sorted((train | test) - listed)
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


def load_transforms(path: Path, check_images: bool = True) -> tuple[list[Frame], np.ndarray | None, np.ndarray | None]:
    """Frames and optional points/colours of the nerfstudio file at `path`."""
    meta = read_json(path)
    raw_frames = meta.get("frames")
    if not isinstance(raw_frames, list) or not raw_frames:
        raise InputError(f"{path}: 'frames' must be a non-empty list")
    model = meta.get("camera_model", "PINHOLE")
    if model not in SUPPORTED_MODELS:
        raise InputError(f"{path}: camera_model {model!r} is not supported (pinhole cameras only)")
    file_paths = []
    for index, raw in enumerate(raw_frames):
        if not isinstance(raw, dict) or not isinstance(raw.get("file_path"), str):
            raise InputError(f"{path}: frame {index} has no 'file_path'")
        file_paths.append(raw["file_path"])
    stems = [Path(p).stem for p in file_paths]
    unique_stems = len(set(stems)) == len(stems)
    splits = _split_of(meta, file_paths, path)
    frames, left_out = [], 0
    for index, (raw, file_path, split) in enumerate(zip(raw_frames, file_paths, splits)):
        if split is None:  # nerfstudio leaves it out too; its image must still exist
            if not (path.parent / file_path).is_file():
                raise InputError(f"{path.parent / file_path}: image file not found (frame {index}, in no split)")
            left_out += 1
            continue
        where = f"{path}: frame {index} ({file_path})"
        fx, fy, cx, cy, width, height = _intrinsics(meta, raw, where)
        if "transform_matrix" not in raw:
            raise InputError(f"{where}: no 'transform_matrix'")
        c2w = opengl_to_opencv(check_rigid(raw["transform_matrix"], where))
        image_path = path.parent / file_path
        if check_images:
            check_image(image_path, width, height)
        name = stems[index] if unique_stems else os.path.splitext(os.path.normpath(file_path))[0].replace(os.sep, "_")
        camera = Camera(fx, fy, cx, cy, width, height, torch.as_tensor(c2w, dtype=torch.float32))
        frames.append(Frame(name, image_path, camera, split))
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
    return frames, points, colors
