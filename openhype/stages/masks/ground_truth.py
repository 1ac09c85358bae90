"""Ground-truth masks of a synthetic scene at four granularities: parts, objects, groups, the room.

For each frame, from the frame's per-pixel object and part id maps: one mask per visible part, per
visible object, per group with a visible member (the union of its members' pixels), and one mask for
the whole room (every pixel: floor, walls and objects). Masks with fewer than `min_pixels` pixels
(too small, or fully occluded) are left out. Every mask carries its level, region id and description.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from openhype.core.errors import InputError
from openhype.stages.masks.base import MaskGenerator, MaskSet, check_image, drop_small
from openhype.stages.masks.regions import describe, group_id_map


class GroundTruthMasks(MaskGenerator):
    """Masks from a synthetic scene's id maps; `info` is the scene's SyntheticInfo."""

    name = "gt"

    def __init__(self, info: Any, min_pixels: int = 20) -> None:
        if info is None:
            raise InputError("preprocess.masks=gt: the scene is not synthetic (it has no ground-truth "
                             "id maps); use --masks classical or --masks sam")
        self.info = info
        self.min_pixels = int(min_pixels)

    def settings(self) -> dict[str, Any]:
        return {"name": self.name, "min_pixels": self.min_pixels}

    def generate(self, image: np.ndarray, frame: Any = None) -> MaskSet:
        if frame is None:
            raise InputError("ground-truth masks need the scene frame, not just its image")
        object_ids, part_ids = self.info.load_ids(frame)
        image = check_image(image, getattr(frame, "name", "image"))
        if object_ids.shape != image.shape[:2] or part_ids.shape != image.shape[:2]:
            raise InputError(f"{frame.name}: id maps {object_ids.shape} do not match the image "
                             f"{image.shape[:2]}")
        return self.from_id_maps(object_ids, part_ids)

    def from_id_maps(self, object_ids: np.ndarray, part_ids: np.ndarray) -> MaskSet:
        """Masks from (H, W) int id maps (0 = none)."""
        group_ids = group_id_map(self.info, object_ids)
        masks, levels, region_ids = [], [], []
        for level, id_map in (("part", part_ids), ("object", object_ids), ("group", group_ids)):
            for region in np.unique(id_map):
                if region == 0:
                    continue
                masks.append(id_map == region)
                levels.append(level)
                region_ids.append(int(region))
        masks.append(np.ones(object_ids.shape, dtype=bool))
        levels.append("room")
        region_ids.append(0)
        descriptions = tuple(describe(self.info, lv, rid) for lv, rid in zip(levels, region_ids))
        mask_set = MaskSet(masks=np.stack(masks), levels=tuple(levels),
                           region_ids=np.array(region_ids, dtype=np.int64), descriptions=descriptions)
        return drop_small(mask_set, self.min_pixels)
