"""Loader for COLMAP sparse models (binary or text) through pycolmap.

Convention: COLMAP stores world-to-camera poses in the OpenCV camera frame with pixel centres at
+0.5, the project's convention, so only the inverse is taken. Images are looked up in the nearest
`images/` folder above the model (`SCENE/images` for `SCENE/sparse/0`). COLMAP has no split: the
LLFF/Mip-NeRF 360 hold-out applies, every 8th image by name (0, 8, 16, ...) is a test view.
Camera models: `openhype.core.data.lens.SUPPORTED_MODELS` (pinhole, radial, OpenCV and fisheye), undistorted
into pinhole cameras. A registered image without its file is an error naming it: the model was made from
those files, so a missing one means the wrong folder. `downscale_factor` N reads `images_N` beside
`images` (nerfstudio's downscaled folders), or without that folder resizes each image on read; the intrinsics
divided by N.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from openhype.core.data.colmap_files import check_model_files
from openhype.core.data.frame import Frame
from openhype.core.data.images import check_image, downscaled_folder
from openhype.core.data.lens import Lens
from openhype.core.data.poses import check_rigid
from openhype.core.errors import InputError
from representations.base import Camera

MODEL_FILES = ("cameras", "images", "points3D")
TEST_EVERY = 8


def has_model(folder: Path) -> bool:
    """Whether `folder` holds a COLMAP model (a cameras.bin or cameras.txt)."""
    return (folder / "cameras.bin").is_file() or (folder / "cameras.txt").is_file()


def find_model(root: Path) -> Path | None:
    """The model folder of `root`: `root/sparse/0`, `root/sparse` or `root` itself."""
    for candidate in (root / "sparse" / "0", root / "sparse", root):
        if candidate.is_dir() and has_model(candidate):
            return candidate
    return None


def _image_folder(model: Path) -> Path:
    for folder in [model, *list(model.parents)[:3]]:
        if (folder / "images").is_dir():
            return folder / "images"
    raise InputError(f"{model}: no images/ folder found beside or above the COLMAP model")


def _lens(colmap_camera, where: str) -> Lens:
    return Lens.checked(colmap_camera.model.name, colmap_camera.width, colmap_camera.height,
                        np.asarray(colmap_camera.params, dtype=np.float64), where)


def load_colmap(model: Path, check_images: bool = True, downscale_factor: int = 1
                ) -> tuple[list[Frame], np.ndarray, np.ndarray]:
    """Frames (registered images, sorted by name) and the model's points and colours."""
    import pycolmap

    for stem in MODEL_FILES:
        if not ((model / f"{stem}.bin").is_file() or (model / f"{stem}.txt").is_file()):
            raise InputError(f"{model}: COLMAP model lacks {stem}.bin / {stem}.txt")
    check_model_files(model)  # before pycolmap, which trusts the declared counts
    try:
        reconstruction = pycolmap.Reconstruction(str(model))
    except Exception as error:  # pycolmap raises plain RuntimeErrors on broken files
        raise InputError(f"{model}: cannot read the COLMAP model ({error})") from None
    images = sorted((image for image in reconstruction.images.values() if image.has_pose),
                    key=lambda image: image.name)
    if not images:
        raise InputError(f"{model}: the COLMAP model has no registered images")
    folder = _image_folder(model)
    downscaled = downscaled_folder(folder.parent, downscale_factor)
    resized = downscale_factor > 1 and downscaled is None
    folder = downscaled or folder
    frames = []
    for index, image in enumerate(images):
        where = f"{model}: image {image.name}"
        lens = stored = _lens(reconstruction.cameras[image.camera_id], where)
        if downscale_factor > 1:
            lens = lens.scaled(downscale_factor)
        w2c = check_rigid(np.asarray(image.cam_from_world().matrix(), dtype=np.float64), where)
        c2w = np.linalg.inv(w2c)
        image_path = folder / image.name
        resized_from = (stored.width, stored.height) if resized else None
        if check_images:
            check_image(image_path, *(resized_from or (lens.width, lens.height)))
        split = "test" if index % TEST_EVERY == 0 else "train"
        camera = Camera(*lens.pinhole(), lens.width, lens.height, torch.as_tensor(c2w, dtype=torch.float32))
        frames.append(Frame(Path(image.name).stem, image_path, camera, split, lens if lens.distorted else None,
                            resized_from))
    points3d = [point for _, point in sorted(reconstruction.points3D.items())]  # file order
    points = np.array([p.xyz for p in points3d], dtype=np.float32).reshape(-1, 3)
    colors = (np.array([p.color for p in points3d], dtype=np.float32).reshape(-1, 3)) / 255.0
    return frames, points, colors
