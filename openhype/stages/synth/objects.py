"""The furniture classes of the synthetic scenes, each built from named parts.

Convention: a builder places its object at floor position `(x, y)` with heading `yaw` (radians about
z; the object's "front" is local -y) and returns an `ObjectSpec`. Sizes are in metres and deliberately
chunky (legs 7 cm, mug handles 4 cm) so that every part covers pixels at 192x144. Part names are the
natural ones, plural where a part is several pieces ("legs", "boards", "books").

| class  | parts                     |
|--------|---------------------------|
| table  | top, legs                 |
| chair  | seat, backrest, legs      |
| lamp   | base, pole, shade         |
| shelf  | boards, books             |
| mug    | body, handle              |
| laptop | screen, keyboard          |
"""

from __future__ import annotations

import dataclasses

import numpy as np

from openhype.stages.synth.geometry import Mesh, box, cylinder, rotation_x, rotation_z
from openhype.stages.synth.textures import Texture

# Named colours (linear RGB in [0, 1]) used for objects and their labels.
COLORS: dict[str, tuple[float, float, float]] = {
    "red": (0.78, 0.16, 0.13),
    "blue": (0.16, 0.32, 0.78),
    "green": (0.2, 0.62, 0.26),
    "yellow": (0.92, 0.76, 0.18),
    "brown": (0.56, 0.36, 0.19),
    "white": (0.88, 0.87, 0.84),
    "grey": (0.5, 0.5, 0.52),
    "black": (0.16, 0.16, 0.18),
    "orange": (0.9, 0.47, 0.14),
    "purple": (0.5, 0.26, 0.62),
}


@dataclasses.dataclass
class Piece:
    """One solid of a part with its own colour `(3,)` and texture."""

    mesh: Mesh
    color: np.ndarray
    texture: Texture


@dataclasses.dataclass
class PartSpec:
    name: str
    pieces: list[Piece]


@dataclasses.dataclass
class ObjectSpec:
    class_name: str
    color_name: str
    parts: list[PartSpec]


def _color(name: str, brightness: float = 1.0) -> np.ndarray:
    return np.clip(np.asarray(COLORS[name]) * brightness, 0.0, 1.0)


class _Placer:
    """Maps local object coordinates (origin on the floor below the object centre) to the world."""

    def __init__(self, x: float, y: float, yaw: float, z: float = 0.0):
        self.rotation = rotation_z(yaw)
        self.origin = np.array([x, y, z])

    def box(self, size, center, rotation=None) -> Mesh:
        local = box(size, center, rotation)
        return local.transformed(self.rotation, self.origin)

    def cylinder(self, radius, height, bottom_center) -> Mesh:
        return cylinder(radius, height, bottom_center).transformed(self.rotation, self.origin)


def _four_legs(place: _Placer, half_x: float, half_y: float, thickness: float, height: float,
               color: np.ndarray, texture: Texture) -> list[Piece]:
    return [Piece(place.box((thickness, thickness, height), (sx * half_x, sy * half_y, height / 2)),
                  color, texture)
            for sx in (-1, 1) for sy in (-1, 1)]


def table(x: float, y: float, yaw: float, color_name: str = "brown", seed: int = 0) -> ObjectSpec:
    """A 1.4 x 0.9 m table, 0.76 m high."""
    place = _Placer(x, y, yaw)
    top_height, thickness = 0.76, 0.06
    top = Piece(place.box((1.4, 0.9, thickness), (0.0, 0.0, top_height - thickness / 2)),
                _color(color_name), Texture("stripes", 0.07, 0.25, seed))
    legs = _four_legs(place, 0.6, 0.35, 0.08, top_height - thickness, _color(color_name, 0.7),
                      Texture("noise", 0.05, 0.3, seed + 1))
    return ObjectSpec("table", color_name, [PartSpec("top", [top]), PartSpec("legs", legs)])


def chair(x: float, y: float, yaw: float, color_name: str, seed: int = 0) -> ObjectSpec:
    """A chair with a 0.46 m seat at 0.46 m height; the backrest is at local +y (behind the sitter)."""
    place = _Placer(x, y, yaw)
    seat_height, thickness, width = 0.46, 0.06, 0.46
    base = _color(color_name)
    seat = Piece(place.box((width, width, thickness), (0.0, 0.0, seat_height - thickness / 2)),
                 base, Texture("checker", 0.06, 0.3, seed))
    back = Piece(place.box((width, 0.06, 0.5), (0.0, width / 2 - 0.03, seat_height + 0.25)),
                 _color(color_name, 0.85), Texture("stripes", 0.05, 0.3, seed + 1))
    legs = _four_legs(place, width / 2 - 0.035, width / 2 - 0.035, 0.07, seat_height - thickness,
                      _color(color_name, 0.55), Texture("noise", 0.04, 0.3, seed + 2))
    return ObjectSpec("chair", color_name, [PartSpec("seat", [seat]), PartSpec("backrest", [back]),
                                            PartSpec("legs", legs)])


def lamp(x: float, y: float, color_name: str = "yellow", seed: int = 0) -> ObjectSpec:
    """A 1.6 m floor lamp: disc base, pole, cylindrical shade."""
    place = _Placer(x, y, 0.0)
    base = Piece(place.cylinder(0.2, 0.06, (0.0, 0.0, 0.0)), _color("black"),
                 Texture("noise", 0.05, 0.3, seed))
    pole = Piece(place.cylinder(0.035, 1.28, (0.0, 0.0, 0.06)), _color("grey"),
                 Texture("stripes", 0.08, 0.25, seed + 1))
    shade = Piece(place.cylinder(0.25, 0.32, (0.0, 0.0, 1.3)), _color(color_name),
                  Texture("checker", 0.07, 0.25, seed + 2))
    return ObjectSpec("lamp", color_name, [PartSpec("base", [base]), PartSpec("pole", [pole]),
                                           PartSpec("shade", [shade])])


def shelf(x: float, y: float, yaw: float, rng: np.random.Generator, color_name: str = "white",
          seed: int = 0) -> ObjectSpec:
    """A 1.0 x 0.32 x 1.6 m bookshelf (front at local -y) with rows of books on three boards."""
    place = _Placer(x, y, yaw)
    width, depth, height, board = 1.0, 0.32, 1.6, 0.04
    wood = _color(color_name, 0.95)
    wood_texture = Texture("noise", 0.06, 0.2, seed)
    boards = [Piece(place.box((board, depth, height), (sx * (width - board) / 2, 0.0, height / 2)),
                    wood, wood_texture) for sx in (-1, 1)]
    levels = [0.05, 0.55, 1.05, height - board / 2]
    boards += [Piece(place.box((width - 2 * board, depth, board), (0.0, 0.0, z)), wood, wood_texture)
               for z in levels]
    book_colors = ["red", "blue", "green", "orange", "purple", "black", "yellow"]
    books = []
    for level in levels[:3]:
        x_cursor = -width / 2 + board + 0.02
        while True:
            thickness = float(rng.uniform(0.05, 0.09))
            book_height = float(rng.uniform(0.24, 0.34))
            if x_cursor + thickness > width / 2 - board - 0.02:
                break
            name = book_colors[int(rng.integers(len(book_colors)))]
            bottom = level + board / 2
            books.append(Piece(place.box((thickness - 0.006, 0.24, book_height),
                                         (x_cursor + thickness / 2, 0.01, bottom + book_height / 2)),
                               _color(name, float(rng.uniform(0.8, 1.05))),
                               Texture("stripes", 0.03, 0.2, seed + len(books))))
            x_cursor += thickness
    return ObjectSpec("shelf", color_name, [PartSpec("boards", boards), PartSpec("books", books)])


def mug(x: float, y: float, z: float, yaw: float, color_name: str, seed: int = 0) -> ObjectSpec:
    """A 14 cm mug standing at height `z`, its handle on local +x."""
    place = _Placer(x, y, yaw, z)
    radius, height = 0.075, 0.14
    body = Piece(place.cylinder(radius, height, (0.0, 0.0, 0.0)), _color(color_name),
                 Texture("checker", 0.03, 0.25, seed))
    handle = Piece(place.box((0.065, 0.04, 0.1), (radius + 0.025, 0.0, 0.07)),
                   _color(color_name, 0.6), Texture("noise", 0.02, 0.2, seed + 1))
    return ObjectSpec("mug", color_name, [PartSpec("body", [body]), PartSpec("handle", [handle])])


def laptop(x: float, y: float, z: float, yaw: float, color_name: str = "grey",
           seed: int = 0) -> ObjectSpec:
    """A 40 cm laptop at height `z`, open, its screen at local +y tilted back by 15 degrees."""
    place = _Placer(x, y, yaw, z)
    width, depth = 0.42, 0.3
    keyboard = Piece(place.box((width, depth, 0.03), (0.0, 0.0, 0.015)), _color(color_name, 0.8),
                     Texture("checker", 0.025, 0.35, seed))
    tilt = rotation_x(np.radians(-15.0))
    screen_height = 0.28
    # The screen is a slab hinged at the back edge of the keyboard.
    center = np.array([0.0, depth / 2 - 0.01, 0.03]) + tilt @ np.array([0.0, 0.0, screen_height / 2])
    screen = Piece(place.box((width, 0.02, screen_height), tuple(center), tilt),
                   _color("black", 1.4), Texture("noise", 0.04, 0.35, seed + 1))
    return ObjectSpec("laptop", color_name, [PartSpec("screen", [screen]),
                                             PartSpec("keyboard", [keyboard])])
