"""Reading and checking RGB images.

Convention: images come back as `(H, W, 3)` uint8 RGB (grey and RGBA are converted). Every failure
(missing, unreadable, truncated, wrong size) is an `InputError` that names the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from openhype.core.errors import InputError


def _decode(path: Path) -> Image.Image:
    """The whole image at `path`, decoded as RGB (a truncated or corrupt file fails here, whatever its format)."""
    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    try:
        with Image.open(path) as image:
            image.load()
            return image.convert("RGB")
    except (OSError, SyntaxError, ValueError, UnidentifiedImageError, Image.DecompressionBombError) as error:
        raise InputError(f"{path}: not a readable image ({error})") from None


def _check_size(path: Path, size: tuple[int, int], width: int, height: int) -> None:
    if size != (width, height):
        raise InputError(f"{path}: image is {size[0]}x{size[1]}, its camera says {width}x{height}")


def check_image(path: Path, width: int, height: int) -> None:
    """Check that `path` is a complete image of `width` x `height`: decoded in full, so a truncated
    JPEG is caught when the scene loads, not after minutes of work."""
    _check_size(path, _decode(path).size, width, height)


def read_rgb(path: Path, width: int, height: int) -> np.ndarray:
    """The image at `path` as (H, W, 3) uint8 RGB, checked against the camera's size."""
    image = _decode(path)
    _check_size(path, image.size, width, height)
    return np.asarray(image)
