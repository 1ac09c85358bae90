"""Solid primitives (boxes and cylinders) as closed, outward-facing triangle meshes.

Convention: world units are metres, z is up. Every primitive is watertight with outward normals, so
open3d can test occupancy against it and a ray always meets its outside first. Each primitive also
lists `anchors`: points ON its surface away from edges (face centres), with their outward normals;
the generator picks a part's reference point from them.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d


@dataclasses.dataclass(frozen=True)
class Mesh:
    """A closed triangle mesh: `vertices (V, 3)` float64, `triangles (T, 3)` int32 (outward winding),
    `anchors (A, 3)` surface points away from edges with outward `anchor_normals (A, 3)`."""

    vertices: np.ndarray
    triangles: np.ndarray
    anchors: np.ndarray
    anchor_normals: np.ndarray

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> Mesh:
        """The mesh moved by `x -> rotation @ x + translation` (rotation (3, 3), translation (3,))."""
        return Mesh(self.vertices @ rotation.T + translation, self.triangles,
                    self.anchors @ rotation.T + translation, self.anchor_normals @ rotation.T)

    @property
    def triangle_areas(self) -> np.ndarray:
        """(T,) area of each triangle."""
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)

    @property
    def triangle_normals(self) -> np.ndarray:
        """(T, 3) outward unit normal of each triangle."""
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        n = np.cross(b - a, c - a)
        return n / np.linalg.norm(n, axis=1, keepdims=True)


def rotation_z(angle: float) -> np.ndarray:
    """(3, 3) rotation by `angle` radians about the z axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_x(angle: float) -> np.ndarray:
    """(3, 3) rotation by `angle` radians about the x axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def box(size: tuple[float, float, float], center: tuple[float, float, float],
        rotation: np.ndarray | None = None) -> Mesh:
    """An axis-aligned box of `size` (x, y, z) centred at the origin, rotated, then moved to `center`."""
    legacy = o3d.geometry.TriangleMesh.create_box(*size)
    vertices = np.asarray(legacy.vertices) - np.asarray(size) / 2.0
    half = np.asarray(size) / 2.0
    normals = np.concatenate([np.eye(3), -np.eye(3)])
    anchors = normals * half[None, :]
    mesh = Mesh(vertices, np.asarray(legacy.triangles, dtype=np.int32), anchors, normals)
    mesh = _outward(mesh)
    return mesh.transformed(np.eye(3) if rotation is None else rotation, np.asarray(center, float))


def cylinder(radius: float, height: float, bottom_center: tuple[float, float, float],
             resolution: int = 32) -> Mesh:
    """An upright (z-axis) cylinder standing on `bottom_center`."""
    legacy = o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution, 1)
    vertices = np.asarray(legacy.vertices)
    angles = np.arange(8) * (2.0 * np.pi / 8) + np.pi / resolution  # mid-facet: exactly on the mesh
    inscribed = radius * np.cos(np.pi / resolution)
    side = np.stack([np.cos(angles), np.sin(angles), np.zeros(8)], axis=1)
    # Cap anchors: the centres and four points at half the radius (a pole may cover the centre).
    cap = np.concatenate([[[0.0, 0.0]], 0.5 * radius * side[::2, :2]])
    top = np.concatenate([cap, np.full((5, 1), height / 2)], axis=1)
    bottom = top * [1.0, 1.0, -1.0]
    anchors = np.concatenate([side * inscribed, top, bottom])
    normals = np.concatenate([side, np.tile([0.0, 0.0, 1.0], (5, 1)), np.tile([0.0, 0.0, -1.0], (5, 1))])
    mesh = _outward(Mesh(vertices, np.asarray(legacy.triangles, dtype=np.int32), anchors, normals))
    offset = np.asarray(bottom_center, float) + np.array([0.0, 0.0, height / 2])
    return mesh.transformed(np.eye(3), offset)


def _outward(mesh: Mesh) -> Mesh:
    """Flip the winding if the mesh's normals point inwards (signed volume < 0)."""
    a, b, c = (mesh.vertices[mesh.triangles[:, k]] for k in range(3))
    signed_volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum()
    if signed_volume < 0:
        return dataclasses.replace(mesh, triangles=mesh.triangles[:, ::-1].copy())
    return mesh


def sample_surface(mesh: Mesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`count` points uniformly by area on the mesh: points (count, 3) and outward normals (count, 3)."""
    areas = mesh.triangle_areas
    chosen = rng.choice(len(areas), size=count, p=areas / areas.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    a, b, c = (mesh.vertices[mesh.triangles[chosen, k]] for k in range(3))
    points = a + u[:, None] * (b - a) + v[:, None] * (c - a)
    return points, mesh.triangle_normals[chosen]
