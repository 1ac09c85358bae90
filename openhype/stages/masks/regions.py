"""Ground-truth regions of a synthetic scene: their descriptions, and matching any mask to one.

Regions form the scene's tree room -> group -> object -> part (an object outside every group hangs
from the room). Descriptions follow the prompt conventions of the synthetic scenes:
part "[PART] of the [OBJ]" (the part's label, e.g. "leg of the red chair"), object "[OBJ]"
("red chair"), group: its member objects joined by "and" ("table and red chair and blue chair"),
the whole room: "room".

A mask from a generator that knows nothing of the ground truth (classical, SAM) is matched by
majority vote on the frame's id maps: it describes the smallest region that holds more than half of
its pixels (a part if one part id covers > 50% of the mask, else an object, else a group, else the room).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from openhype.stages.masks.base import MaskSet

ROOM_DESCRIPTION = "room"
MAJORITY = 0.5


def describe(info: Any, level: str, region_id: int) -> str:
    """The ground-truth description of region (level, region_id) of `info` (a SyntheticInfo)."""
    if level == "part":
        return info.part(int(region_id)).label
    if level == "object":
        return info.object(int(region_id)).label
    if level == "group":
        group = info.group(int(region_id))
        return " and ".join(info.object(o).label for o in group.object_ids)
    if level == "room":
        return ROOM_DESCRIPTION
    raise ValueError(f"no description for level {level!r}")


def group_id_map(info: Any, object_ids: np.ndarray) -> np.ndarray:
    """(H, W) object ids -> (H, W) group ids (0 where the object is in no group, or no object)."""
    lookup = np.zeros(int(object_ids.max(initial=0)) + 1, dtype=np.int64)
    for obj in info.objects:
        if obj.group_id is not None and obj.id < len(lookup):
            lookup[obj.id] = obj.group_id
    return lookup[object_ids]


def _majority(ids: np.ndarray) -> tuple[int, float]:
    """Most frequent id among `ids` (1-D) and its fraction."""
    values, counts = np.unique(ids, return_counts=True)
    best = int(np.argmax(counts))
    return int(values[best]), float(counts[best]) / max(len(ids), 1)


def match_regions(masks: np.ndarray, info: Any, object_ids: np.ndarray, part_ids: np.ndarray) -> MaskSet:
    """Describe masks (N, H, W) bool by majority vote of the id maps (each (H, W) int); see module doc."""
    group_ids = group_id_map(info, object_ids)
    levels, region_ids = [], []
    for mask in masks:
        found = ("room", 0)
        for level, id_map in (("part", part_ids), ("object", object_ids), ("group", group_ids)):
            region, fraction = _majority(id_map[mask])
            if region != 0 and fraction > MAJORITY:
                found = (level, region)
                break
        levels.append(found[0])
        region_ids.append(found[1])
    descriptions = tuple(describe(info, level, rid) for level, rid in zip(levels, region_ids))
    return MaskSet(masks=np.asarray(masks, dtype=bool), levels=tuple(levels),
                   region_ids=np.array(region_ids, dtype=np.int64), descriptions=descriptions)


def describe_with_ground_truth(mask_set: MaskSet, info: Any, object_ids: np.ndarray,
                               part_ids: np.ndarray) -> MaskSet:
    """`mask_set` with every mask described: masks that already carry a description keep it."""
    if mask_set.described or len(mask_set) == 0:
        return mask_set
    matched = match_regions(mask_set.masks, info, object_ids, part_ids)
    keep = [bool(d) for d in mask_set.descriptions]
    return MaskSet(
        masks=mask_set.masks,
        levels=tuple(old if k else new for old, new, k in zip(mask_set.levels, matched.levels, keep)),
        region_ids=np.where(keep, mask_set.region_ids, matched.region_ids),
        descriptions=tuple(old if k else new for old, new, k in
                           zip(mask_set.descriptions, matched.descriptions, keep)),
    )
