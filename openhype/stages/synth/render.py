"""Ray casting a scene model with open3d's RaycastingScene.

Convention: cameras are `representations.base.Camera` (OpenCV: x right, y down, z forward, pixel
centres at +0.5). Rays are cast with camera-frame directions whose z component is 1, so the hit
parameter IS the z-depth. One ray per pixel; a pixel's colour is the textured, shaded colour of the
surface point it hits (the same function gives the surface points their colours).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d

from openhype.stages.synth.model import SceneModel
from openhype.stages.synth.textures import shaded_color
from representations.base import Camera


@dataclasses.dataclass
class ViewRender:
    """rgb (H, W, 3) uint8; object_ids, part_ids (H, W) int32 (0 = room or nothing);
    depth (H, W) float32 z-depth, inf where the ray hits nothing."""

    rgb: np.ndarray
    object_ids: np.ndarray
    part_ids: np.ndarray
    depth: np.ndarray


class Renderer:
    """Holds the ray-casting scene of one `SceneModel`."""

    def __init__(self, model: SceneModel):
        self.model = model
        self.scene = o3d.t.geometry.RaycastingScene()
        geometry_ids = [int(self.scene.add_triangles(
            o3d.core.Tensor(piece.mesh.vertices.astype(np.float32)),
            o3d.core.Tensor(piece.mesh.triangles.astype(np.uint32)))) for piece in model.pieces]
        # open3d geometry id -> index into `model.pieces`
        self._piece_of_geometry = np.full(max(geometry_ids) + 1, -1, np.int64)
        self._piece_of_geometry[geometry_ids] = np.arange(len(geometry_ids))

    def piece_index(self, geometry_ids: np.ndarray) -> np.ndarray:
        """Piece index per hit (-1 for a miss) from open3d geometry ids `(N,)`."""
        ids = geometry_ids.astype(np.int64)
        valid = ids != o3d.t.geometry.RaycastingScene.INVALID_ID
        out = np.full(len(ids), -1, np.int64)
        out[valid] = self._piece_of_geometry[ids[valid]]
        return out

    def occupied(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: which points lie inside some solid."""
        query = o3d.core.Tensor(points.astype(np.float32))
        return self.scene.compute_occupancy(query).numpy().astype(bool)

    def free_distance(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(N,) distance along unit `directions (N, 3)` from `origins (N, 3)` to the first hit."""
        rays = o3d.core.Tensor(np.concatenate([origins, directions], axis=1).astype(np.float32))
        return self.scene.cast_rays(rays)["t_hit"].numpy().astype(np.float64)

    def render(self, camera: Camera) -> ViewRender:
        width, height = camera.width, camera.height
        cols, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        directions_cam = np.stack([(cols - camera.cx) / camera.fx, (rows - camera.cy) / camera.fy,
                                   np.ones_like(cols)], axis=-1).reshape(-1, 3)
        c2w = camera.camera_to_world.numpy().astype(np.float64)
        directions = directions_cam @ c2w[:3, :3].T
        origins = np.broadcast_to(c2w[:3, 3], directions.shape)
        rays = o3d.core.Tensor(np.concatenate([origins, directions], axis=1).astype(np.float32))
        hits = self.scene.cast_rays(rays)
        t_hit = hits["t_hit"].numpy().astype(np.float64)
        pieces = self.piece_index(hits["geometry_ids"].numpy())
        normals = hits["primitive_normals"].numpy().astype(np.float64)
        points = origins + t_hit[:, None] * directions

        rgb = np.zeros((len(pieces), 3))
        for index in np.unique(pieces[pieces >= 0]):
            mask = pieces == index
            piece = self.model.pieces[index]
            rgb[mask] = shaded_color(piece.color, piece.texture, points[mask], normals[mask])
        hit = pieces >= 0
        object_ids = np.zeros(len(pieces), np.int32)
        part_ids = np.zeros(len(pieces), np.int32)
        object_ids[hit] = self.model.piece_object_ids[pieces[hit]]
        part_ids[hit] = self.model.piece_part_ids[pieces[hit]]
        depth = np.where(hit, t_hit, np.inf).astype(np.float32)
        shape = (height, width)
        return ViewRender((np.round(rgb * 255.0)).astype(np.uint8).reshape(height, width, 3),
                          object_ids.reshape(shape), part_ids.reshape(shape), depth.reshape(shape))
