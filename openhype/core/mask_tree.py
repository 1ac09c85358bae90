"""The containment tree of one image's masks, as the authors' release builds it.

Procedure (DESIGN.md, "Facts of the authors' release", hierarchy from masks):
1. Every mask is cleaned by a 3x3 majority filter: a pixel stays set when >= 5 of the 9 pixels of its
   3x3 neighbourhood are set (pixels outside the image count as unset). Masks left with fewer than
   `min_area` pixels (default 1: empty ones) are dropped (the release would keep an empty mask; it has
   no feature and no pixels to supervise).
2. Masks are sorted by ascending area (stable, so equal areas keep their input order).
3. For each mask j, small to large, and each larger mask i still alive: if IoU(i, j) > 0.95, or IoU of i
   with one of j's current parents > 0.95, then i is a duplicate and is dropped (the smaller is kept);
   else if |i ∩ j| / |j| > 0.5, i is a parent of j.
4. Parents of j are kept in ascending area; the immediate parent is the smallest. Children of i are the
   masks that list i among their parents.

Indices in the result refer to the kept masks in ascending-area order (`Hierarchy.masks`);
`Hierarchy.source_index` maps them back to the input order, so metadata can follow the masks.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from openhype.core.errors import InputError

DUPLICATE_IOU = 0.95
PARENT_FRACTION = 0.5
MAJORITY_MIN_SET = 5  # of the 9 pixels of a 3x3 neighbourhood


@dataclasses.dataclass
class MaskTree:
    """The containment tree of one image's K masks (indices in ascending-area order): the one record of
    it, built here and stored with the image's masks (`openhype.core.mask_data`).

    parents[k]: indices of all masks containing k, ascending area (parents[k][0] is the immediate one).
    children[k]: indices of all masks that k contains, ascending area.
    """

    parents: list[list[int]]
    children: list[list[int]]

    def __len__(self) -> int:
        return len(self.parents)

    @property
    def parent(self) -> np.ndarray:
        """(K,) int64: the immediate (smallest) parent of each mask, -1 for a root."""
        return np.array([p[0] if p else -1 for p in self.parents], dtype=np.int64)

    def view_roots(self) -> np.ndarray:
        """(K,) bool: the mask that contains every other mask of the image (the view as a whole, the root
        of its hierarchy; a ground-truth room), if there is one; a single mask is not one."""
        roots = np.zeros(len(self), dtype=bool)
        for k, children in enumerate(self.children):
            roots[k] = len(self) > 1 and len(children) == len(self) - 1
        return roots

    def as_tree(self) -> dict[int, dict[str, list[int]]]:
        """mask index -> {"parents": [...], "children": [...]}, the release's per-image storage."""
        return {k: {"parents": list(self.parents[k]), "children": list(self.children[k])} for k in range(len(self))}


@dataclasses.dataclass
class Hierarchy:
    """Kept masks and their containment tree.

    masks: (K, H, W) bool, ascending area, cleaned.
    source_index: (K,) int64, position of each kept mask in the input.
    tree: the `MaskTree` of the kept masks.
    """

    masks: np.ndarray
    source_index: np.ndarray
    tree: MaskTree


def majority_filter(masks: np.ndarray) -> np.ndarray:
    """(N, H, W) bool -> (N, H, W) bool: keep a pixel when >= 5 of its 3x3 neighbourhood are set."""
    counts = ndimage.uniform_filter(masks.astype(np.float32), size=(1, 3, 3), mode="constant") * 9.0
    # uniform_filter sums in float; round before comparing so 5/9*9 is not 4.9999.
    return np.rint(counts) >= MAJORITY_MIN_SET


def check_masks(masks: np.ndarray, where: str = "masks") -> np.ndarray:
    """Validate a mask stack: (N, H, W) boolean with N >= 1; returns it as bool."""
    masks = np.asarray(masks)
    if masks.ndim != 3:
        raise InputError(f"{where}: expected a (N, H, W) mask stack, got shape {masks.shape}")
    if masks.shape[0] == 0:
        raise InputError(f"{where}: the mask set is empty")
    if masks.dtype != bool:
        if not np.isin(masks, (0, 1)).all():
            raise InputError(f"{where}: masks must be boolean (0/1), got dtype {masks.dtype}")
        masks = masks.astype(bool)
    return masks


def build_hierarchy(masks: np.ndarray, clean: bool = True, min_area: int = 1) -> Hierarchy:
    """Build the containment tree of `masks` (N, H, W) bool; see the module docstring."""
    masks = check_masks(masks)
    cleaned = majority_filter(masks) if clean else masks
    areas = cleaned.reshape(len(cleaned), -1).sum(axis=1)
    order = [int(i) for i in np.argsort(areas, kind="stable") if areas[i] >= max(int(min_area), 1)]
    if not order:
        raise InputError(f"masks: no mask keeps {max(int(min_area), 1)} or more pixels after the 3x3 "
                         "majority filter")

    flat = cleaned[order].reshape(len(order), -1).astype(np.float32)
    # All pairwise intersections at once; exact in float32 up to 2^24 pixels per mask.
    intersection = flat @ flat.T
    area = np.diag(intersection).copy()
    union = area[:, None] + area[None, :] - intersection
    iou = intersection / np.maximum(union, 1.0)
    inside_fraction = intersection / area[:, None]  # [j, i] = |i ∩ j| / |j|

    count = len(order)
    alive = np.ones(count, dtype=bool)
    parents: list[list[int]] = [[] for _ in range(count)]
    for j in range(count):
        if not alive[j]:
            continue
        for i in range(j + 1, count):
            if not alive[i]:
                continue
            if iou[i, j] > DUPLICATE_IOU or any(iou[i, p] > DUPLICATE_IOU for p in parents[j]):
                alive[i] = False
            elif inside_fraction[j, i] > PARENT_FRACTION:
                parents[j].append(i)

    kept = np.flatnonzero(alive)
    new_index = {int(old): new for new, old in enumerate(kept)}
    kept_parents = [[new_index[p] for p in parents[old] if alive[p]] for old in kept]
    kept_children: list[list[int]] = [[] for _ in kept]
    for child, plist in enumerate(kept_parents):
        for parent in plist:
            kept_children[parent].append(child)
    source = np.array([order[old] for old in kept], dtype=np.int64)
    return Hierarchy(masks=cleaned[source], source_index=source, tree=MaskTree(kept_parents, kept_children))


def smallest_covering_mask(masks: np.ndarray) -> np.ndarray:
    """(N, H, W) bool in ascending area -> (H, W) int64: index of the smallest mask covering each
    pixel (the first in order), -1 where no mask covers it."""
    covered = masks.any(axis=0)
    first = np.argmax(masks, axis=0).astype(np.int64)
    first[~covered] = -1
    return first
