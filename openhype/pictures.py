"""Pictures people look at: relevancy heat maps over renders, written as PNG.

Convention: images are (H, W, 3) float in [0, 1] or uint8; relevancy maps (H, W) float (any range:
each map is min-max scaled for display, and the caption says so where it matters).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from PIL import Image

from openhype import atomic


def to_uint8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def heat(relevancy: np.ndarray, colormap: str = "turbo") -> np.ndarray:
    """(H, W) -> (H, W, 3) float colours of the min-max scaled map."""
    scaled = relevancy - relevancy.min()
    scaled = scaled / (scaled.max() + 1e-9)
    return colormaps[colormap](scaled)[..., :3]


def overlay(rgb: np.ndarray, relevancy: np.ndarray, strength: float = 0.6) -> np.ndarray:
    """The heat map blended over a (dimmed) render: (H, W, 3) float."""
    base = rgb.astype(np.float64) / (255.0 if rgb.dtype == np.uint8 else 1.0)
    return (1 - strength) * base + strength * heat(relevancy)


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write (H, W, 3) float or uint8 as PNG, atomically."""
    with atomic.atomic_path(Path(path)) as temporary:
        Image.fromarray(to_uint8(image)).save(temporary, format="PNG")


def side_by_side(*images: np.ndarray, gap: int = 2) -> np.ndarray:
    """Images of one height next to each other with white gaps: (H, sum W, 3) float."""
    height = images[0].shape[0]
    spacer = np.ones((height, gap, 3))
    parts = []
    for index, image in enumerate(images):
        parts.append(to_uint8(image).astype(np.float64) / 255.0)
        if index < len(images) - 1:
            parts.append(spacer)
    return np.concatenate(parts, axis=1)
