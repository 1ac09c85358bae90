"""Mask generators: image -> masks at several granularities (see `base` for the convention).

`build_mask_generator(config, scene)` picks one by `config.masks`: "gt" (a synthetic scene's ground
truth), "classical" (weight-free superpixel merging), "sam" (segment-anything, user checkpoint).
"""

from __future__ import annotations

from typing import Any

from openhype.core.config import PreprocessConfig
from openhype.core.errors import InputError
from openhype.stages.masks.base import LEVELS, MaskGenerator, MaskSet, drop_small
from representations.settings import choices

MASK_GENERATORS = choices(PreprocessConfig, "masks")


def build_mask_generator(config: Any, scene: Any = None) -> MaskGenerator:
    """The generator named by `config.masks` (a PreprocessConfig); `scene` is needed for "gt"."""
    kind = config.masks
    if kind == "gt":
        from openhype.stages.masks.ground_truth import GroundTruthMasks

        return GroundTruthMasks(getattr(scene, "synthetic", None), min_pixels=config.min_mask_pixels)
    if kind == "classical":
        from openhype.stages.masks.classical import ClassicalMasks

        return ClassicalMasks(min_pixels=config.min_mask_pixels)
    if kind == "sam":
        from openhype.core.device import resolve_device
        from openhype.stages.masks.sam import SamMasks

        return SamMasks.from_checkpoint(config.sam_checkpoint, config.sam_model_type,
                                        device=resolve_device(config.device, "preprocess.device"),
                                        min_pixels=config.min_mask_pixels,
                                        points_per_side=config.sam_points_per_side,
                                        pred_iou_thresh=config.sam_pred_iou_thresh,
                                        stability_score_thresh=config.sam_stability_score_thresh)
    raise InputError(f"preprocess.masks: unknown mask generator {kind!r} "
                     f"(known: {', '.join(MASK_GENERATORS)})")


__all__ = ["LEVELS", "MASK_GENERATORS", "MaskGenerator", "MaskSet", "build_mask_generator", "drop_small"]
