"""Reading and checking RGB images.

Convention: images come back as `(H, W, 3)` uint8 RGB. Grey becomes RGB; 16-bit images are scaled from
[0, 65535] (not clipped); an image with transparency is composited on white (nerfstudio's default
background for images with alpha). EXIF orientation: the camera's size decides. An image stored at the
camera's size is used as stored, as COLMAP, nerfstudio and instant-ngp read it (none of them applies the
EXIF orientation, so their poses refer to the stored pixels); one whose EXIF-rotated size is the camera's
(the poses were made on the displayed image) is rotated as displayed. An image read at another size than
stored (`stored`: its size on disk) is resized by area averaging (cv2.INTER_AREA, as a downscaled copy is
made). Every failure (missing, unreadable,
truncated, wrong size) is an `InputError` that names the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from openhype.core.errors import InputError

_SIXTEEN_BIT_MODES = ("I;16", "I;16B", "I;16L", "I")  # PIL's modes of a 16-bit grey PNG or TIFF
_BACKGROUND = 255.0  # white


def _decode(path: Path) -> Image.Image:
    """The whole image at `path`, decoded (a truncated or corrupt file fails here, whatever its format)."""
    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    try:
        with Image.open(path) as image:
            image.load()
            return image.copy()
    except (OSError, SyntaxError, ValueError, UnidentifiedImageError, Image.DecompressionBombError) as error:
        raise InputError(f"{path}: not a readable image ({error})") from None


def _oriented(path: Path, image: Image.Image, width: int, height: int) -> Image.Image:
    """`image` as stored, or as displayed (EXIF orientation) where only that has the camera's size."""
    if image.size == (width, height):
        return image
    displayed = ImageOps.exif_transpose(image)
    if displayed.size == (width, height):
        return displayed
    raise InputError(f"{path}: image is {image.size[0]}x{image.size[1]}, its camera says {width}x{height}")


def _rgb(image: Image.Image) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a decoded image of any mode."""
    if image.mode in _SIXTEEN_BIT_MODES:
        grey = np.asarray(image, dtype=np.float64) * (255.0 / 65535.0)
        return np.repeat(np.clip(np.rint(grey), 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    if image.mode in ("RGBA", "LA", "PA") or (image.mode == "P" and "transparency" in image.info):
        rgba = np.asarray(image.convert("RGBA"), dtype=np.float64)
        alpha = rgba[..., 3:] / 255.0
        return np.rint(rgba[..., :3] * alpha + _BACKGROUND * (1.0 - alpha)).astype(np.uint8)
    return np.asarray(image.convert("RGB"))


def downscaled_folder(parent: Path, factor: int) -> Path | None:
    """nerfstudio's `parent/images_N` of the images downscaled `factor` times, or None where there is no such
    folder (factor 1, or the images are resized on read)."""
    folder = parent / f"images_{factor}"
    return folder if factor > 1 and folder.is_dir() else None


def check_image(path: Path, width: int, height: int) -> None:
    """Check that `path` is a complete image of `width` x `height`: decoded in full, so a truncated
    JPEG is caught when the scene loads, not after minutes of work."""
    _oriented(path, _decode(path), width, height)


def read_rgb(path: Path, width: int, height: int, stored: tuple[int, int] | None = None) -> np.ndarray:
    """The image at `path` as (H, W, 3) uint8 RGB, checked against the camera's size, or against `stored`
    (width, height) and then resized to the camera's."""
    if stored is None:
        return _rgb(_oriented(path, _decode(path), width, height))
    import cv2

    image = _rgb(_oriented(path, _decode(path), *stored))
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
