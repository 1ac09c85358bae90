"""The scene model: every solid of the room and the objects, with scene-wide ids and labels.

Convention: the tree uses the scene schema's types (`openhype.core.data.synthetic_schema`); object ids run
1..K and part ids 1..P over the whole scene in layout order; the room's solids carry id 0 in both.
Labels: an object is "[CLASS]", or "[COLOUR] [CLASS]" where two or more instances share the class
("red chair"); a part is "[PART] of the [OBJECT LABEL]" ("legs of the red chair").
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np

from openhype.core.data.synthetic_schema import GroupInfo, ObjectInfo, PartInfo
from openhype.stages.synth.layout import Layout
from openhype.stages.synth.objects import COLORS, Piece


@dataclasses.dataclass
class SceneModel:
    """All solids in one list: `pieces[i]` has object id `piece_object_ids[i]` and part id
    `piece_part_ids[i]` (both 0 for the room)."""

    pieces: list[Piece]
    piece_object_ids: np.ndarray
    piece_part_ids: np.ndarray
    objects: list[ObjectInfo]
    groups: list[GroupInfo]

    def part_pieces(self, part_id: int) -> list[Piece]:
        return [p for p, pid in zip(self.pieces, self.piece_part_ids) if pid == part_id]


def object_labels(class_names: list[str], color_names: list[str]) -> list[str]:
    """Labels with the colour only where a class has several instances; those must differ in colour."""
    counts = collections.Counter(class_names)
    labels = [f"{color} {cls}" if counts[cls] > 1 else cls for cls, color in zip(class_names, color_names)]
    duplicates = [label for label, n in collections.Counter(labels).items() if n > 1]
    if duplicates:
        raise ValueError(f"two objects share the label {duplicates[0]!r}; give them distinct colours")
    return labels


def build_model(layout: Layout) -> SceneModel:
    """Number the objects, parts and groups of `layout` and flatten its solids."""
    group_of = {member: g for g, group in enumerate(layout.groups, start=1) for member in group.members}
    labels = object_labels([o.class_name for o in layout.objects], [o.color_name for o in layout.objects])
    pieces = list(layout.room)
    object_ids = [0] * len(pieces)
    part_ids = [0] * len(pieces)
    entries = []
    next_part = 1
    for index, (spec, label) in enumerate(zip(layout.objects, labels)):
        if spec.color_name not in COLORS:
            raise ValueError(f"unknown colour {spec.color_name!r}")
        object_id = index + 1
        parts = []
        for part in spec.parts:
            parts.append(PartInfo(next_part, part.name, f"{part.name} of the {label}", object_id))
            pieces += part.pieces
            object_ids += [object_id] * len(part.pieces)
            part_ids += [next_part] * len(part.pieces)
            next_part += 1
        entries.append(ObjectInfo(object_id, spec.class_name, label, spec.color_name, group_of.get(index), parts,
                                  tuple(float(v) for v in COLORS[spec.color_name])))
    groups = [GroupInfo(g, group.name, [m + 1 for m in group.members])
              for g, group in enumerate(layout.groups, start=1)]
    return SceneModel(pieces, np.asarray(object_ids, np.int32), np.asarray(part_ids, np.int32),
                      entries, groups)
