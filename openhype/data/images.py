"""Reading and checking RGB images.

Convention: images come back as `(H, W, 3)` uint8 RGB (grey and RGBA are converted). Every failure
(missing, unreadable, truncated, wrong size) is an `InputError` that names the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from openhype.errors import InputError


def check_image(path: Path, width: int, height: int) -> None:
    """Check that `path` is an image of `width` x `height` without decoding all of it.

    `Image.verify` walks the whole file for PNG (chunk CRCs, so a truncated PNG fails here); for
    formats where it cannot, corruption surfaces in `read_rgb`."""
    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    try:
        with Image.open(path) as image:
            size = image.size
            image.verify()
    except (OSError, SyntaxError, ValueError, UnidentifiedImageError, Image.DecompressionBombError) as error:
        raise InputError(f"{path}: not a readable image ({error})") from None
    if size != (width, height):
        raise InputError(f"{path}: image is {size[0]}x{size[1]}, its camera says {width}x{height}")


def read_rgb(path: Path, width: int, height: int) -> np.ndarray:
    """The image at `path` as (H, W, 3) uint8 RGB, checked against the camera's size."""
    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    try:
        with Image.open(path) as image:
            image.load()
            rgb = np.asarray(image.convert("RGB"))
    except (OSError, SyntaxError, ValueError, UnidentifiedImageError, Image.DecompressionBombError) as error:
        raise InputError(f"{path}: not a readable image ({error})") from None
    if rgb.shape[:2] != (height, width):
        raise InputError(f"{path}: image is {rgb.shape[1]}x{rgb.shape[0]}, its camera says {width}x{height}")
    return rgb
