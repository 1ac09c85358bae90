"""The schema of a synthetic scene's `scene.json`: the one definition its writer (`openhype.stages.synth`) and its
reader (`openhype.core.data.synthetic_info`) share.

Convention: object ids 1..K and part ids 1..P are unique over the scene; 0 is the room. Labels: objects
"[OBJ]" ("red chair", colour only where a class has several instances), parts "[PART] of the [OBJ]".
`scene.json` holds `format`, `version`, the id-map path templates (`ID_MAP_PATHS`), `min_prompt_pixels`,
the groups and the objects with their parts (a part's `anchor` is a point on its visible surface, world
units; bounds are the part's axis-aligned box), plus writer-specific extras (config, room) readers ignore.
"""

from __future__ import annotations

import dataclasses
from typing import Any

SCENE_FORMAT = "openhype-synthetic"
SCENE_VERSION = 1
# what every per-frame file of a synthetic scene is called ({name} is the frame name)
ID_MAP_PATHS = {"objects": "ids/objects/{name}.png", "parts": "ids/parts/{name}.png", "depth": "depth/{name}.npy",
                "annotations": "annotations/{name}.json"}
# the test annotations again, as label files of other benchmarks' formats (`openhype.core.labels`)
LABEL_FOLDERS = {"lerf-ovs": "labels/lerf-ovs", "scannetpp": "labels/scannetpp"}

Vector = tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class PartInfo:
    id: int
    name: str
    label: str
    object_id: int
    anchor: Vector | None = None  # filled in once the scene is rendered
    bounds_min: Vector | None = None
    bounds_max: Vector | None = None


@dataclasses.dataclass(frozen=True)
class ObjectInfo:
    id: int
    class_name: str
    label: str
    color_name: str
    group_id: int | None
    parts: list[PartInfo]
    color_rgb: Vector | None = None


@dataclasses.dataclass(frozen=True)
class GroupInfo:
    id: int
    name: str
    object_ids: list[int]


def _vector(values: Vector | None) -> list[float] | None:
    return None if values is None else [round(float(v), 6) for v in values]


def scene_json(objects: list[ObjectInfo], groups: list[GroupInfo], min_prompt_pixels: int,
               extras: dict[str, Any] | None = None) -> dict[str, Any]:
    """The content of scene.json."""
    return {
        "format": SCENE_FORMAT, "version": SCENE_VERSION, **(extras or {}),
        "id_maps": dict(ID_MAP_PATHS), "min_prompt_pixels": int(min_prompt_pixels),
        "groups": [{"id": g.id, "name": g.name, "object_ids": list(g.object_ids)} for g in groups],
        "objects": [{"id": o.id, "class": o.class_name, "label": o.label, "color_name": o.color_name,
                     "color_rgb": _vector(o.color_rgb), "group_id": o.group_id,
                     "parts": [{"id": p.id, "name": p.name, "label": p.label, "anchor": _vector(p.anchor),
                                "bounds_min": _vector(p.bounds_min), "bounds_max": _vector(p.bounds_max)}
                               for p in o.parts]} for o in objects],
    }


def _optional_vector(values: Any) -> Vector | None:
    return None if values is None else tuple(float(v) for v in values)


def parse_scene_json(data: dict[str, Any]) -> tuple[list[ObjectInfo], list[GroupInfo], dict[str, str], int]:
    """(objects, groups, id-map path templates, min prompt pixels) of scene.json content; raises ValueError,
    KeyError or TypeError when it is malformed (the reader names the file)."""
    if data.get("format") != SCENE_FORMAT:
        raise ValueError(f"format is {data.get('format')!r}, expected {SCENE_FORMAT!r}")
    objects = []
    for item in data["objects"]:
        parts = [PartInfo(int(p["id"]), str(p["name"]), str(p["label"]), int(item["id"]),
                          _optional_vector(p.get("anchor")), _optional_vector(p.get("bounds_min")),
                          _optional_vector(p.get("bounds_max"))) for p in item["parts"]]
        group_id = item["group_id"]
        objects.append(ObjectInfo(int(item["id"]), str(item["class"]), str(item["label"]), str(item["color_name"]),
                                  None if group_id is None else int(group_id), parts,
                                  _optional_vector(item.get("color_rgb"))))
    groups = [GroupInfo(int(g["id"]), str(g["name"]), [int(i) for i in g["object_ids"]]) for g in data["groups"]]
    paths = {key: str(data["id_maps"][key]) for key in ID_MAP_PATHS}
    return objects, groups, paths, int(data["min_prompt_pixels"])
