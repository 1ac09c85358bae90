"""Prompts of one test view, with ground-truth masks and boxes, from its id maps.

Convention: an object prompt is the object's label ("red chair"), a part prompt the part's label
("legs of the red chair"). A prompt is listed only when its region covers at least `min_pixels`
pixels of the view. Boxes are inclusive pixel bounds `(x0, y0, x1, y1)`. Masks are stored as COCO
uncompressed run-length encodings (`{"size": [H, W], "counts": [...]}`, column-major, starting with
a run of zeros), which pycocotools and other tools read (`openhype.core.data.synthetic_info.decode_rle`
reads them back).
"""

from __future__ import annotations

import numpy as np

from openhype.stages.synth.model import SceneModel


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Inclusive (x0, y0, x1, y1) of a non-empty (H, W) bool mask."""
    rows, cols = np.nonzero(mask)
    return int(cols.min()), int(rows.min()), int(cols.max()), int(rows.max())


def encode_rle(mask: np.ndarray) -> dict:
    """COCO uncompressed RLE of an (H, W) bool mask."""
    flat = mask.astype(np.int8).flatten(order="F")
    edges = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1, [len(flat)]])
    counts = np.diff(edges).tolist()
    if len(flat) and flat[0]:
        counts = [0] + counts  # COCO runs start with zeros
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": [int(c) for c in counts]}


def view_prompts(model: SceneModel, object_ids: np.ndarray, part_ids: np.ndarray,
                 min_pixels: int) -> list[dict]:
    """The prompts visible in a view with id maps `object_ids`, `part_ids` (H, W)."""
    prompts = []
    for entry in model.objects:
        levels = [("object", entry.label, object_ids == entry.id, None)]
        levels += [("part", part.label, part_ids == part.id, part.id) for part in entry.parts]
        for kind, prompt, mask, part_id in levels:
            pixels = int(mask.sum())
            if pixels < min_pixels:
                continue
            prompts.append({"prompt": prompt, "kind": kind, "object_id": entry.id, "part_id": part_id,
                            "pixels": pixels, "box": list(mask_box(mask)), "mask": encode_rle(mask)})
    return prompts
