"""Procedural solid textures and the fixed shading of the synthetic scenes.

Convention: every texture is a function of the WORLD-space surface point `(N, 3)`, so the pattern a
camera sees is the same from every view (3D-consistent); it returns a brightness factor `(N,)` that
modulates a part's base colour. Shading is Lambertian under two fixed directional lights and does not
depend on the viewer, so a surface point has one colour (used for the splat initialisation points).
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Two fixed lights (a key light from above and a weaker fill from the side) plus an ambient term.
_KEY_LIGHT = np.array([0.35, -0.25, 1.0]) / np.linalg.norm([0.35, -0.25, 1.0])
_FILL_LIGHT = np.array([-0.6, 0.7, 0.3]) / np.linalg.norm([-0.6, 0.7, 0.3])
_AMBIENT, _KEY, _FILL = 0.38, 0.47, 0.2


@dataclasses.dataclass(frozen=True)
class Texture:
    """A solid texture: `kind` checker | stripes | noise, feature size `scale` (metres) and
    `contrast` in [0, 1] (0 = flat colour)."""

    kind: str
    scale: float
    contrast: float = 0.35
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("checker", "stripes", "noise"):
            raise ValueError(f"unknown texture kind {self.kind!r}")


def _hash3(cells: np.ndarray, seed: int) -> np.ndarray:
    """A deterministic pseudo-random value in [0, 1) per integer lattice cell `(..., 3)`."""
    c = cells.astype(np.int64)
    h = (c[..., 0] * 73856093) ^ (c[..., 1] * 19349663) ^ (c[..., 2] * 83492791) ^ (seed * 2654435761)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF).astype(np.float64) / float(0x1000000)


def value_noise(points: np.ndarray, scale: float, seed: int = 0) -> np.ndarray:
    """Two octaves of trilinear value noise in [0, 1] at `points (N, 3)`."""
    total = np.zeros(len(points))
    weight_sum = 0.0
    for octave, weight in ((1.0, 0.65), (2.7, 0.35)):
        p = points / (scale / octave)
        base = np.floor(p)
        frac = p - base
        smooth = frac * frac * (3.0 - 2.0 * frac)  # smoothstep hides the lattice
        value = np.zeros(len(points))
        for corner in np.ndindex(2, 2, 2):
            offset = np.array(corner)
            corner_weight = np.prod(np.where(offset, smooth, 1.0 - smooth), axis=1)
            value += corner_weight * _hash3(base + offset, seed + int(octave * 7))
        total += weight * value
        weight_sum += weight
    return total / weight_sum


def pattern(texture: Texture, points: np.ndarray) -> np.ndarray:
    """The texture's pattern in [0, 1] at world `points (N, 3)`."""
    # A small offset keeps axis-aligned faces off the lattice planes (no flicker at cell borders).
    p = points + 0.0137
    if texture.kind == "checker":
        cells = np.floor(p / texture.scale).astype(np.int64)
        return ((cells.sum(axis=1) & 1).astype(np.float64) * 0.75
                + 0.25 * value_noise(points, texture.scale * 0.5, texture.seed))
    if texture.kind == "stripes":
        phase = (p[:, 0] + 0.6 * p[:, 1] + 0.35 * p[:, 2]) / texture.scale
        return 0.5 + 0.5 * np.sin(2.0 * np.pi * phase)
    return value_noise(points, texture.scale, texture.seed)


def albedo(base_color: np.ndarray, texture: Texture, points: np.ndarray) -> np.ndarray:
    """Textured colour `(N, 3)` in [0, 1] of a part with `base_color (3,)` at `points (N, 3)`."""
    factor = 1.0 - texture.contrast + texture.contrast * 2.0 * pattern(texture, points)
    return np.clip(base_color[None, :] * factor[:, None], 0.0, 1.0)


def shading(normals: np.ndarray) -> np.ndarray:
    """Lambertian brightness `(N,)` for outward unit `normals (N, 3)`."""
    return (_AMBIENT + _KEY * np.clip(normals @ _KEY_LIGHT, 0.0, None)
            + _FILL * np.clip(normals @ _FILL_LIGHT, 0.0, None))


def shaded_color(base_color: np.ndarray, texture: Texture, points: np.ndarray,
                 normals: np.ndarray) -> np.ndarray:
    """The final colour `(N, 3)` in [0, 1] of surface points with outward `normals (N, 3)`."""
    return np.clip(albedo(base_color, texture, points) * shading(normals)[:, None], 0.0, 1.0)
