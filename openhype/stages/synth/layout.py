"""The default room and what stands in it, with the object groups.

Convention: z up, metres, the origin at the floor centre. The room is 7 x 6 x 2.8 m; its floor,
walls and ceiling are thick slabs OUTSIDE the interior, so their inner faces point into the room
(outward normals of closed solids, like every other primitive). Room surfaces carry id 0.

Groups (the level above objects): "dining set" = the table with its two chairs; "desk things" = the
laptop and the two mugs standing on the table (kept a separate group so that "things on the table"
and "table with chairs" are two distinct regions of the hierarchy). The lamp and the shelf stand
alone (no group).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from openhype.stages.synth import objects
from openhype.stages.synth.geometry import box
from openhype.stages.synth.objects import ObjectSpec, Piece
from openhype.stages.synth.textures import Texture

ROOM_HALF_X, ROOM_HALF_Y, ROOM_HEIGHT = 3.5, 3.0, 2.8
TABLE_TOP_HEIGHT = 0.76


@dataclasses.dataclass
class GroupSpec:
    name: str
    members: list[int]  # indices into `Layout.objects`


@dataclasses.dataclass
class Layout:
    room: list[Piece]
    objects: list[ObjectSpec]
    groups: list[GroupSpec]


def room_pieces(seed: int) -> list[Piece]:
    """Floor (checker tiles), four walls and a ceiling (noise plaster)."""
    slab = 0.2
    hx, hy, h = ROOM_HALF_X, ROOM_HALF_Y, ROOM_HEIGHT
    span_x, span_y = 2 * hx + 2 * slab, 2 * hy + 2 * slab
    floor = Piece(box((span_x, span_y, slab), (0.0, 0.0, -slab / 2)), np.array([0.62, 0.5, 0.38]),
                  Texture("checker", 0.5, 0.3, seed))
    ceiling = Piece(box((span_x, span_y, slab), (0.0, 0.0, h + slab / 2)), np.array([0.9, 0.9, 0.88]),
                    Texture("noise", 0.4, 0.15, seed + 1))
    wall_colors = [np.array([0.72, 0.78, 0.7]), np.array([0.8, 0.74, 0.66])]
    walls = [
        Piece(box((slab, span_y, h), (sx * (hx + slab / 2), 0.0, h / 2)), wall_colors[0],
              Texture("noise", 0.3, 0.25, seed + 2)) for sx in (-1, 1)
    ] + [
        Piece(box((span_x, slab, h), (0.0, sy * (hy + slab / 2), h / 2)), wall_colors[1],
              Texture("noise", 0.3, 0.25, seed + 3)) for sy in (-1, 1)
    ]
    return [floor, ceiling] + walls


def default_layout(seed: int) -> Layout:
    """The embedded default scene: 8 objects of 6 classes, two groups. `seed` varies book sizes
    and colours and the texture noise, not the furniture's positions."""
    rng = np.random.default_rng(seed + 1000)
    top = TABLE_TOP_HEIGHT
    items = [
        objects.table(0.0, 0.0, 0.0, seed=seed + 10),
        objects.chair(0.0, -0.78, 0.0 + np.pi, "red", seed=seed + 20),   # backrest away from table
        objects.chair(0.05, 0.78, 0.0, "blue", seed=seed + 30),
        objects.laptop(0.3, 0.02, top, np.pi, seed=seed + 40),           # screen towards -y side
        objects.mug(-0.38, 0.18, top, 0.3, "yellow", seed=seed + 50),
        objects.mug(-0.52, -0.2, top, 2.2, "green", seed=seed + 60),
        objects.lamp(-2.75, 2.25, "orange", seed=seed + 70),
        objects.shelf(1.6, ROOM_HALF_Y - 0.17, 0.0, rng, seed=seed + 80),
    ]
    groups = [GroupSpec("dining set", [0, 1, 2]), GroupSpec("desk things", [3, 4, 5])]
    return Layout(room_pieces(seed), items, groups)
