"""File formats of a synthetic scene (all read by other tools).

Convention: every writer takes the scene directory it fills (the caller makes that directory atomic)
and paths relative to it. Poses enter as OpenCV camera-to-world `Camera`s; nerfstudio wants OpenGL
camera-to-world (y up, z backward), COLMAP world-to-camera as a unit quaternion (qw, qx, qy, qz) and a
translation.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from representations.base import Camera
from representations.ply import vertex_table, write_ply

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


def write_rgb_png(path: Path, rgb: np.ndarray) -> None:
    """An 8-bit RGB PNG of `rgb (H, W, 3)` uint8."""
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb, mode="RGB").save(path)


def write_id_png(path: Path, ids: np.ndarray) -> None:
    """A 16-bit grey PNG of `ids (H, W)` (values below 65536)."""
    if ids.max(initial=0) > 65535 or ids.min(initial=0) < 0:
        raise ValueError("ids do not fit a 16-bit PNG")
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(ids.astype(np.uint16)).save(path)


def write_depth(path: Path, depth: np.ndarray) -> None:
    """`depth (H, W)` float32 as .npy."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, depth.astype(np.float32))


def _json(path: Path, value) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(value, indent=2) + "\n")


def write_transforms(path: Path, cameras: list[Camera], image_paths: list[str], split: list[str],
                     ply_path: str | None) -> None:
    """nerfstudio transforms.json: shared intrinsics, OpenGL c2w per frame, split file lists."""
    first = cameras[0]
    frames = []
    for camera, image_path in zip(cameras, image_paths):
        c2w_gl = camera.camera_to_world.numpy().astype(np.float64) @ OPENCV_TO_OPENGL
        frames.append({"file_path": image_path, "transform_matrix": c2w_gl.tolist()})
    meta = {"camera_model": "PINHOLE", "fl_x": float(first.fx), "fl_y": float(first.fy),
            "cx": float(first.cx), "cy": float(first.cy), "w": first.width, "h": first.height, "frames": frames,
            "train_filenames": [p for p, s in zip(image_paths, split) if s == "train"],
            "val_filenames": [p for p, s in zip(image_paths, split) if s == "test"],
            "test_filenames": [p for p, s in zip(image_paths, split) if s == "test"]}
    if ply_path is not None:
        meta["ply_file_path"] = ply_path
    _json(path, meta)


def write_colmap_text(folder: Path, cameras: list[Camera], image_names: list[str],
                      points: np.ndarray, colors: np.ndarray) -> None:
    """cameras.txt (one PINHOLE camera), images.txt (w2c per image, no 2D points), points3D.txt
    (`points (N, 3)`, `colors (N, 3)` in [0, 1], empty tracks)."""
    folder.mkdir(parents=True, exist_ok=True)
    first = cameras[0]
    (folder / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        "1 PINHOLE {} {} {}\n".format(
            first.width, first.height, " ".join(f"{float(v):.17g}" for v in (first.fx, first.fy, first.cx, first.cy))))
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for image_id, (camera, name) in enumerate(zip(cameras, image_names), start=1):
        if (camera.fx, camera.fy, camera.cx, camera.cy) != (first.fx, first.fy, first.cx, first.cy):
            raise ValueError("the COLMAP writer expects one shared camera")
        c2w = camera.camera_to_world.numpy().astype(np.float64)
        rotation = c2w[:3, :3].T
        translation = -rotation @ c2w[:3, 3]
        qx, qy, qz, qw = Rotation.from_matrix(rotation).as_quat()
        values = " ".join(f"{v:.12g}" for v in (qw, qx, qy, qz, *translation))
        lines += [f"{image_id} {values} 1 {name}", ""]
    (folder / "images.txt").write_text("\n".join(lines) + "\n")
    rgb = np.round(np.clip(colors, 0.0, 1.0) * 255).astype(int)
    point_lines = ["# 3D point list with one line of data per point:",
                   "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    point_lines += [f"{i} {x:.6f} {y:.6f} {z:.6f} {r} {g} {b} 0"
                    for i, ((x, y, z), (r, g, b)) in enumerate(zip(points, rgb), start=1)]
    (folder / "points3D.txt").write_text("\n".join(point_lines) + "\n")


def write_points_ply(path: Path, points: np.ndarray, colors: np.ndarray) -> None:
    """A binary PLY of `points (N, 3)` with uchar red/green/blue (nerfstudio's `ply_file_path`)."""
    rgb = np.round(np.clip(colors, 0.0, 1.0) * 255).astype(np.uint8)
    table = vertex_table({"x": points[:, 0], "y": points[:, 1], "z": points[:, 2],
                          "red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2]},
                         dtypes={"red": "u1", "green": "u1", "blue": "u1"})
    path.parent.mkdir(parents=True, exist_ok=True)
    write_ply(path, table)


def write_json(path: Path, value) -> None:
    """Pretty JSON (scene.json, annotations)."""
    _json(path, value)
