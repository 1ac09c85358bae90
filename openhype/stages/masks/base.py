"""What a mask generator returns, and the interface every generator implements.

Convention: a `MaskSet` holds one image's masks as an (N, H, W) bool stack in no particular order,
with per-mask metadata that later stages use to describe the masks:
- `levels[n]`: the ground-truth level of the region mask n shows: "part", "object", "group", "room",
  or "unknown" (any scene that is not synthetic, or a mask not yet matched to the ground truth).
- `region_ids[n]`: the id of that region at its level (part id, object id, group id; 0 for the room;
  -1 when unknown). Ids of different levels may coincide: a region is the pair (level, id).
- `descriptions[n]`: the region's ground-truth description ("leg of the red chair", "red chair",
  "table and red chair and blue chair", "room"), or "" when unknown.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any

import numpy as np

from openhype.core.errors import InputError

LEVELS = ("part", "object", "group", "room", "unknown")
UNKNOWN = "unknown"


@dataclasses.dataclass
class MaskSet:
    """One image's masks. masks: (N, H, W) bool; levels, descriptions: N strings; region_ids: (N,)."""

    masks: np.ndarray
    levels: tuple[str, ...] = ()
    region_ids: np.ndarray | None = None
    descriptions: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        masks = np.asarray(self.masks)
        if masks.ndim != 3:
            raise InputError(f"masks: expected a (N, H, W) stack, got shape {masks.shape}")
        if masks.dtype != bool:
            raise InputError(f"masks: expected dtype bool, got {masks.dtype}")
        count = len(masks)
        self.masks = masks
        self.levels = tuple(self.levels) if self.levels else (UNKNOWN,) * count
        self.region_ids = (np.full(count, -1, dtype=np.int64) if self.region_ids is None
                           else np.asarray(self.region_ids, dtype=np.int64))
        self.descriptions = tuple(self.descriptions) if self.descriptions else ("",) * count
        for name, value in (("levels", self.levels), ("region_ids", self.region_ids),
                            ("descriptions", self.descriptions)):
            if len(value) != count:
                raise InputError(f"masks: {name} has {len(value)} entries for {count} masks")
        bad = sorted(set(self.levels) - set(LEVELS))
        if bad:
            raise InputError(f"masks: unknown level {bad[0]!r} (known: {', '.join(LEVELS)})")

    def __len__(self) -> int:
        return len(self.masks)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the image the masks belong to."""
        return tuple(self.masks.shape[1:])  # type: ignore[return-value]

    @property
    def described(self) -> bool:
        """Whether every mask carries a ground-truth description."""
        return len(self) > 0 and all(self.descriptions)

    def subset(self, index: Any) -> MaskSet:
        """The masks at `index` (integer array or boolean selector), metadata kept in step."""
        index = np.arange(len(self))[index]
        return MaskSet(masks=self.masks[index], levels=tuple(self.levels[i] for i in index),
                       region_ids=self.region_ids[index],
                       descriptions=tuple(self.descriptions[i] for i in index))


def drop_small(mask_set: MaskSet, min_pixels: int) -> MaskSet:
    """The masks with at least `min_pixels` pixels (too small to crop or supervise otherwise)."""
    areas = mask_set.masks.sum(axis=(1, 2))  # (N,); reshape(N, -1) cannot infer a width when N is 0
    return mask_set.subset(areas >= max(int(min_pixels), 1))


class MaskGenerator(abc.ABC):
    """image -> masks at several granularities.

    `generate(image, frame)`: image (H, W, 3) uint8; `frame` is the scene's `Frame` (generators that
    need more than pixels, such as the ground truth, read it; others ignore it). Returns a `MaskSet`
    whose masks are (N, H, W); N may be 0 when nothing was found.
    """

    #: short name recorded in the outputs ("gt", "classical", "sam")
    name: str = ""

    @abc.abstractmethod
    def generate(self, image: np.ndarray, frame: Any = None) -> MaskSet:
        ...

    def settings(self) -> dict[str, Any]:
        """Every setting that changes the masks (goes into the preprocess cache key)."""
        return {"name": self.name}


def check_image(image: np.ndarray, where: str = "image") -> np.ndarray:
    """Validate an (H, W, 3) uint8 image."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"{where}: expected an (H, W, 3) image, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise InputError(f"{where}: expected dtype uint8, got {image.dtype}")
    return image
