"""Surface samples of a scene model: coloured points for splat initialisation and part anchors.

Convention: points are sampled uniformly by area on every solid, then those that lie inside another
solid (a leg's top face under the table top, a book's back against the shelf) are dropped, since no
camera can see them. A point's colour is the same view-independent shaded colour the renderer gives
it. A part's anchor is a face centre of one of its solids that is exposed, not facing down, with
free space in front, and nearest the centre of the part's bounding box: a point ON the visible surface, away from edges.
"""

from __future__ import annotations

import numpy as np

from openhype.stages.synth.geometry import sample_surface
from openhype.stages.synth.model import SceneModel
from openhype.stages.synth.render import Renderer
from openhype.stages.synth.textures import shaded_color

_PROBE = 2e-3  # metres along the normal to probe occupancy just outside a surface
_CLEARANCE = 0.5  # free space an anchor needs in front: it faces the room, not a wall or a neighbour


def surface_points(model: SceneModel, renderer: Renderer, count: int, object_share: float,
                   interior: tuple[np.ndarray, np.ndarray],
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """About `count` exposed surface points `(N, 3)` float32 with colours `(N, 3)` float32 in [0, 1];
    `object_share` of them on the objects (the rest on the room), by area within each. Points
    outside the room's `interior` box (low (3,), high (3,)), e.g. the outer faces of the wall
    slabs, are dropped too."""
    low, high = interior[0] - 1e-3, interior[1] + 1e-3
    room = model.piece_object_ids == 0
    areas = np.array([piece.mesh.triangle_areas.sum() for piece in model.pieces])
    budget = np.zeros(len(areas))
    budget[~room] = count * object_share * areas[~room] / areas[~room].sum()
    budget[room] = count * (1.0 - object_share) * areas[room] / areas[room].sum()
    all_points, all_colors = [], []
    def exposed(piece, points, normals):
        inside = np.all((points >= low) & (points <= high), axis=1)
        return inside & ~renderer.occupied(points + _PROBE * normals)

    for piece, n in zip(model.pieces, np.maximum(1, np.round(budget)).astype(int)):
        # A trial draw measures the exposed share of the solid's area, so that the final draw
        # puts about `n` points on its visible faces.
        trial_points, trial_normals = sample_surface(piece.mesh, int(n), rng)
        share = exposed(piece, trial_points, trial_normals).mean()
        if share == 0:
            continue
        points, normals = sample_surface(piece.mesh, int(np.ceil(n / share)), rng)
        keep = exposed(piece, points, normals)
        all_points.append(points[keep])
        all_colors.append(shaded_color(piece.color, piece.texture, points[keep], normals[keep]))
    return (np.concatenate(all_points).astype(np.float32), np.concatenate(all_colors).astype(np.float32))


def part_anchor(model: SceneModel, renderer: Renderer, part_id: int) -> np.ndarray:
    """(3,) a surface point of part `part_id` (see the module docstring)."""
    pieces = model.part_pieces(part_id)
    vertices = np.concatenate([p.mesh.vertices for p in pieces])
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2.0
    anchors = np.concatenate([p.mesh.anchors for p in pieces])
    normals = np.concatenate([p.mesh.anchor_normals for p in pieces])
    usable = ((~renderer.occupied(anchors + _PROBE * normals)) & (normals[:, 2] > -0.5)
              & (renderer.free_distance(anchors + _PROBE * normals, normals) > _CLEARANCE))
    if not usable.any():
        raise ValueError(f"part {part_id} has no exposed face")
    candidates = anchors[usable]
    return candidates[np.argmin(np.linalg.norm(candidates - centre, axis=1))]
