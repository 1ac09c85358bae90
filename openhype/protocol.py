"""The segmentation and localisation protocol of the authors' release, with filters scaled to the image.

Pure functions of relevancy maps, masks and boxes (the evaluation loop is `openhype.evaluation`).

Convention: relevancy maps are `(H, W)` float arrays; masks `(H, W)` bool; boxes `(x0, y0, x1, y1)`
inclusive pixel coordinates. IoU and accuracy are reported in percent.

The release's filters (30x30 box, 7x7 mode) were set for ~979 px wide images; on small synthetic
views they would erase thin parts, so both scale with the width (size * W / 979, at least 1) and the
sizes used go into the protocol card (DESIGN.md, "Query and evaluation"). Filters extend the border
pixels (`nearest`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy import ndimage

from hyperbolic import lorentz
from openhype.config import QueryConfig

REFERENCE_WIDTH = 979
REFERENCE_BOX = 30
REFERENCE_MODE = 7


@dataclasses.dataclass(frozen=True)
class Protocol:
    steps: int
    aggregation: str
    canonical_phrases: tuple[str, ...]
    relevancy_temperature: float
    threshold: float
    box_filter: int
    mode_filter: int
    image_width: int

    @classmethod
    def for_width(cls, width: int, query: QueryConfig) -> Protocol:
        def scaled(size: int) -> int:
            return max(1, int(round(size * width / REFERENCE_WIDTH)))

        return cls(query.steps, query.aggregation, tuple(query.canonical_phrases), query.relevancy_temperature,
                   query.threshold, scaled(REFERENCE_BOX), scaled(REFERENCE_MODE), width)

    def card(self) -> dict[str, Any]:
        """Every constant used, for results.json."""
        card = dataclasses.asdict(self)
        card["canonical_phrases"] = list(self.canonical_phrases)
        card.update({
            "geodesic_span": lorentz.GEODESIC_SPAN, "boundary_radius": "asinh(2^15)",
            "filter_scaling": f"size * W / {REFERENCE_WIDTH}, at least 1 (reference {REFERENCE_BOX}x{REFERENCE_BOX} "
                              f"box, {REFERENCE_MODE}x{REFERENCE_MODE} mode)",
            "filter_border": "nearest",
            "normalisation": "0.5 (R + box(R)); min-max (+1e-9); x2 - 1; clip [0, 1]",
            "segmentation": f"normalised > {self.threshold}, then mode filter",
            "localisation": "maximum pixel(s) of box(0.5 (R + box(R))); hit if one lies in the GT box (inclusive)",
        })
        return card


def _box(values: np.ndarray, size: int) -> np.ndarray:
    return ndimage.uniform_filter(values.astype(np.float64), size=size, mode="nearest")


def smoothed(relevancy: np.ndarray, protocol: Protocol) -> np.ndarray:
    """R' = 0.5 (R + box(R))."""
    return 0.5 * (relevancy + _box(relevancy, protocol.box_filter))


def normalised(relevancy: np.ndarray, protocol: Protocol) -> np.ndarray:
    """Smoothed, min-max normalised, stretched to the upper half and clipped: (H, W) in [0, 1]."""
    value = smoothed(relevancy, protocol)
    value = value - value.min()
    value = value / (value.max() + 1e-9)
    return np.clip(value * 2.0 - 1.0, 0.0, 1.0)


def segment(relevancy: np.ndarray, protocol: Protocol) -> np.ndarray:
    """The predicted mask of a relevancy map (threshold, then majority (mode) filter)."""
    mask = normalised(relevancy, protocol) > protocol.threshold
    if protocol.mode_filter > 1:
        mask = _box(mask, protocol.mode_filter) > 0.5
    return mask


def localisation_peaks(relevancy: np.ndarray, protocol: Protocol) -> np.ndarray:
    """(H, W) bool: the pixel(s) of maximum box-filtered smoothed relevancy. A flat map localises
    nothing (every pixel would be a maximum and hit every box)."""
    value = _box(smoothed(relevancy, protocol), protocol.box_filter)
    if value.max() - value.min() <= 1e-9:
        return np.zeros(value.shape, dtype=bool)
    return value >= value.max() - 1e-12


def iou(prediction: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union in percent (0 when both are empty)."""
    union = np.logical_or(prediction, truth).sum()
    return 0.0 if union == 0 else 100.0 * float(np.logical_and(prediction, truth).sum()) / float(union)


def hit(peaks: np.ndarray, box: tuple[int, int, int, int]) -> bool:
    x0, y0, x1, y1 = box
    return bool(peaks[y0:y1 + 1, x0:x1 + 1].any())


def summarise(prompts: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean IoU and accuracy (percent) overall and per prompt kind."""
    summary = {}
    for group in ("overall", "object", "part"):
        chosen = [p for p in prompts if group == "overall" or p["kind"] == group]
        summary[group] = {
            "miou": float(np.mean([p["iou"] for p in chosen])) if chosen else float("nan"),
            "acc": float(100.0 * np.mean([p["hit"] for p in chosen])) if chosen else float("nan"),
            "count": len(chosen),
        }
    return summary
