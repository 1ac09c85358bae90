"""Odd image kinds read as the capture's camera sees them: EXIF-rotated, RGBA, grey, 16-bit, palette with
transparency; a corrupt or wrongly sized image is one error naming the file."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from openhype.core.data.images import check_image, read_rgb
from openhype.core.errors import InputError

WIDTH, HEIGHT = 8, 6
EXIF_ORIENTATION = 0x0112


def pattern() -> np.ndarray:
    """(H, W, 3) uint8 with every pixel distinct, so a turn or a flip shows."""
    values = np.arange(HEIGHT * WIDTH * 3, dtype=np.uint16).reshape(HEIGHT, WIDTH, 3)
    return (values * 255 // values.max()).astype(np.uint8)


def test_rgb_and_grey(tmp_path):
    Image.fromarray(pattern()).save(tmp_path / "rgb.png")
    assert np.array_equal(read_rgb(tmp_path / "rgb.png", WIDTH, HEIGHT), pattern())
    grey = pattern()[..., 0]
    Image.fromarray(grey, mode="L").save(tmp_path / "grey.png")
    assert np.array_equal(read_rgb(tmp_path / "grey.png", WIDTH, HEIGHT), np.repeat(grey[..., None], 3, 2))


def test_sixteen_bit_images_are_scaled_not_clipped(tmp_path):
    grey = np.linspace(0, 65535, WIDTH * HEIGHT).reshape(HEIGHT, WIDTH).astype(np.uint16)
    Image.fromarray(grey).save(tmp_path / "grey16.png")
    assert Image.open(tmp_path / "grey16.png").mode == "I;16"
    image = read_rgb(tmp_path / "grey16.png", WIDTH, HEIGHT)
    assert np.array_equal(image[..., 0], np.rint(grey / 257.0).astype(np.uint8))
    assert image[..., 0].max() == 255 and image[..., 0].min() == 0 and len(np.unique(image)) > 40
    import cv2

    colour = (pattern().astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "rgb16.png"), colour[..., ::-1])  # a 16-bit RGB PNG (cv2 writes BGR)
    assert np.array_equal(read_rgb(tmp_path / "rgb16.png", WIDTH, HEIGHT), pattern())


def test_transparency_is_composited_on_white(tmp_path):
    rgb = pattern()
    alpha = np.zeros((HEIGHT, WIDTH), np.uint8)
    alpha[:, : WIDTH // 2] = 255
    alpha[0, -1] = 128
    Image.fromarray(np.dstack([rgb, alpha]), mode="RGBA").save(tmp_path / "rgba.png")
    image = read_rgb(tmp_path / "rgba.png", WIDTH, HEIGHT)
    assert np.array_equal(image[:, : WIDTH // 2], rgb[:, : WIDTH // 2])
    assert (image[1:, WIDTH // 2:] == 255).all()
    half = np.rint(rgb[0, -1].astype(float) * 128 / 255 + 255 * 127 / 255).astype(np.uint8)
    assert np.array_equal(image[0, -1], half)
    Image.fromarray(np.dstack([rgb[..., 0], alpha]), mode="LA").save(tmp_path / "la.png")
    assert (read_rgb(tmp_path / "la.png", WIDTH, HEIGHT)[1:, WIDTH // 2:] == 255).all()
    palette = Image.fromarray(rgb).quantize(16)
    palette.info["transparency"] = 0
    palette.save(tmp_path / "palette.png", transparency=0)
    image = read_rgb(tmp_path / "palette.png", WIDTH, HEIGHT)
    assert (image[np.asarray(Image.open(tmp_path / "palette.png")) == 0] == 255).all()


def _exif_rotated(path, stored: np.ndarray, orientation: int) -> None:
    image = Image.fromarray(stored)
    exif = image.getexif()
    exif[EXIF_ORIENTATION] = orientation
    image.save(path, exif=exif)


def test_exif_orientation_the_camera_size_decides(tmp_path):
    # Orientation 6: displayed turned 90 degrees clockwise. Stored 8x6, displayed 6x8.
    path = tmp_path / "turned.png"
    _exif_rotated(path, pattern(), 6)
    # a camera of the stored size: as stored (COLMAP, nerfstudio and instant-ngp ignore EXIF orientation)
    assert np.array_equal(read_rgb(path, WIDTH, HEIGHT), pattern())
    # a camera of the displayed size: the poses were made on the displayed image
    displayed = read_rgb(path, HEIGHT, WIDTH)
    assert np.array_equal(displayed, np.rot90(pattern(), k=-1))
    check_image(path, HEIGHT, WIDTH)
    with pytest.raises(InputError, match="turned.png: image is 8x6, its camera says 7x8"):
        read_rgb(path, 7, 8)


def test_a_corrupt_jpeg_names_the_file(tmp_path):
    path = tmp_path / "broken.jpg"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(path, quality=90)
    data = path.read_bytes()
    path.write_bytes(data[:200] + bytes(len(data) - 200))  # header kept, the entropy-coded data zeroed
    with pytest.raises(InputError, match="broken.jpg: not a readable image"):
        check_image(path, 64, 64)
