"""SAM's automatic masks (segment-anything), from a checkpoint file the user gives.

`SamMasks.from_checkpoint(path, model_type)` builds the model ("vit_h", "vit_l" or "vit_b", matching
the checkpoint: sam_vit_h_4b8939.pth etc.) and wraps `SamAutomaticMaskGenerator` with the given
settings (segment-anything's defaults, tuned for ViT-H). SAM's output records
({"segmentation": (H, W) bool or RLE, "area": ..., ...}) become a `MaskSet`; ordering and
de-duplication are left to the containment tree. segment-anything is imported only here:
`pip install segment-anything` (or the project's `[sam]` extra).
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from openhype.core.config import PreprocessConfig
from openhype.core.errors import InputError
from openhype.stages.masks.base import MaskGenerator, MaskSet, check_image, drop_small
from representations.settings import choices

SAM_MODEL_TYPES = choices(PreprocessConfig, "sam_model_type")


def _import_segment_anything() -> Any:
    try:
        import segment_anything
    except ImportError:
        raise InputError("--masks sam needs segment-anything: pip install segment-anything "
                         "(or pip install 'openhype[sam]')") from None
    return segment_anything


def load_sam(checkpoint: str | Path | None, model_type: str = "vit_h", device: str = "cpu") -> Any:
    """The SAM model of `model_type` with the weights at `checkpoint` (a local file)."""
    if not checkpoint:
        raise InputError("preprocess.sam_checkpoint: --masks sam needs a SAM checkpoint file; download "
                         "one (e.g. sam_vit_h_4b8939.pth) and pass --set preprocess.sam_checkpoint=PATH")
    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise InputError(f"preprocess.sam_checkpoint: {path}: no such file")
    if model_type not in SAM_MODEL_TYPES:
        raise InputError(f"preprocess.sam_model_type: {model_type!r} is not one of {', '.join(SAM_MODEL_TYPES)}")
    segment_anything = _import_segment_anything()
    try:
        model = segment_anything.sam_model_registry[model_type](checkpoint=str(path))
    except (RuntimeError, KeyError, OSError, ValueError, EOFError, pickle.UnpicklingError) as error:
        raise InputError(f"preprocess.sam_checkpoint: {path}: not a {model_type} SAM checkpoint "
                         f"({str(error).splitlines()[0]})") from None
    return model.to(device).eval()


def masks_from_sam_records(records: list[dict[str, Any]], shape: tuple[int, int]) -> np.ndarray:
    """SAM's output records -> (N, H, W) bool; accepts binary masks and uncompressed RLE."""
    masks = []
    for index, record in enumerate(records):
        segmentation = record.get("segmentation")
        if isinstance(segmentation, dict):  # output_mode="uncompressed_rle"
            from segment_anything.utils.amg import rle_to_mask

            segmentation = rle_to_mask(segmentation)
        segmentation = np.asarray(segmentation)
        if segmentation.shape != tuple(shape):
            raise InputError(f"SAM record {index}: mask shape {segmentation.shape} is not the image's {shape}")
        masks.append(segmentation.astype(bool))
    return np.stack(masks) if masks else np.zeros((0, *shape), dtype=bool)


class SamMasks(MaskGenerator):
    """SAM's automatic mask generator around a loaded `model` (a segment_anything `Sam`)."""

    name = "sam"

    def __init__(self, model: Any, min_pixels: int = 20, checkpoint: str | None = None,
                 **generator_settings: Any) -> None:
        segment_anything = _import_segment_anything()
        self.min_pixels = int(min_pixels)
        self.checkpoint = checkpoint
        self.generator_settings = dict(generator_settings)
        self._generator = segment_anything.SamAutomaticMaskGenerator(model, **generator_settings)

    @classmethod
    def from_checkpoint(cls, checkpoint: str | None, model_type: str = "vit_h", device: str = "cpu",
                        min_pixels: int = 20, **generator_settings: Any) -> SamMasks:
        model = load_sam(checkpoint, model_type, device)
        generator = cls(model, min_pixels=min_pixels, checkpoint=str(checkpoint), **generator_settings)
        generator.model_type = model_type
        return generator

    def settings(self) -> dict[str, Any]:
        return {"name": self.name, "min_pixels": self.min_pixels, "checkpoint": self.checkpoint,
                "model_type": getattr(self, "model_type", None), **self.generator_settings}

    def generate(self, image: np.ndarray, frame: Any = None) -> MaskSet:
        image = check_image(image)
        records = self._generator.generate(image)
        masks = masks_from_sam_records(records, image.shape[:2])
        return drop_small(MaskSet(masks=masks), self.min_pixels)
