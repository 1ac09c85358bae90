"""The segmentation and localisation protocols: OpenHype's (scaled filters) and LangSplat's (LERF-OVS).

Pure functions of relevancy maps, masks and boxes (the evaluation loop is `openhype.outputs.evaluation`).

Convention: relevancy maps are `(H, W)` float arrays (per step: `(H, W, T)`); masks `(H, W)` bool; boxes
`(x0, y0, x1, y1)` inclusive pixel coordinates, several per prompt (a hit in any counts). IoU and accuracy
are reported in percent.

Preset "openhype" (the authors' release): the steps are aggregated first; the release's filters (30x30
box, 7x7 mode) were set for ~979 px wide images, and on small views they would erase thin parts, so both
scale with the width (size * W / 979, at least 1); filters extend the border pixels (`nearest`);
localisation takes the maximum of box(0.5 (R + box(R))). The sizes used go into the protocol card
(DESIGN.md, "Query and evaluation").

Preset "langsplat" (LangSplat's LERF-OVS evaluation, so numbers can be set beside that literature): every
geodesic step is a level; per level R' = 0.5 (R + box30(R)) with OpenCV's filter2D (reflect-101 border,
float32), min-max normalised, x2 - 1, clipped, > threshold, then LangSplat's 7x7 majority smoothing (its
window stops one pixel short of the last row and column, reproduced as is); the level kept for the IoU
is the one whose R' has the highest maximum. Localisation takes, per level, the maxima of box30(R), keeps
the level of the highest, and hits when one maximum lies in a box. Filters are not scaled (full-size
images).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy import ndimage

from hyperbolic import lorentz
from openhype.core.config import QueryConfig
from openhype.core.labels import hit_any
from openhype.core.scaling import upper_half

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
    preset: str = "openhype"
    negatives: str = "stepwise"
    decoding: str = "exact"

    @classmethod
    def for_width(cls, width: int, query: QueryConfig) -> Protocol:
        def scaled(size: int) -> int:
            return max(1, int(round(size * width / REFERENCE_WIDTH)))

        if query.protocol == "langsplat":
            box, mode, aggregation = REFERENCE_BOX, REFERENCE_MODE, "level with the highest smoothed relevancy"
        else:
            box, mode, aggregation = scaled(REFERENCE_BOX), scaled(REFERENCE_MODE), query.aggregation
        decoding = "exact: every pixel" if query.exact else \
            f"each distinct feature once (tangent vectors equal on a grid of {query.quantum:g} share a decode)"
        if query.path == "gaussians":
            decoding = (f"the Gaussians' {query.gaussian_features} features: each geodesic decoded once, every "
                        "prompt scored per Gaussian and its relevancy composited by the rasteriser (the origin's "
                        "relevancy behind the Gaussians)")
        return cls(query.steps, aggregation, tuple(query.canonical_phrases), query.relevancy_temperature,
                   query.threshold, box, mode, width, query.protocol, query.negatives, decoding)

    @property
    def per_step(self) -> bool:
        """Whether the protocol scores each step's map (langsplat) rather than the aggregated map."""
        return self.preset == "langsplat"

    def card(self) -> dict[str, Any]:
        """Every constant used, for results.json."""
        card = dataclasses.asdict(self)
        card["canonical_phrases"] = list(self.canonical_phrases)
        card.update({"geodesic_span": lorentz.GEODESIC_SPAN, "boundary_radius": "asinh(2^15)",
                     "negatives": {"stepwise": "canonical phrases at every step (min_j softmax)",
                                   "aggregated": "canonical phrases after aggregating each similarity",
                                   "none": "no canonical phrases (the similarity)"}[self.negatives]})
        if self.preset == "langsplat":
            card.update({
                "filter_scaling": "none (LangSplat's LERF-OVS evaluation)", "filter_border": "reflect-101 (cv2)",
                "normalisation": "per step: 0.5 (R + box30(R)) (cv2.filter2D, float32); min-max (+1e-9); x2 - 1; "
                                 "clip [0, 1]",
                "segmentation": f"normalised > {self.threshold}, LangSplat's 7x7 majority smoothing; the step with "
                                "the highest smoothed maximum",
                "localisation": "per step the maxima of box30(R); the step with the highest; hit if one lies in "
                                "a GT box (inclusive)",
            })
        else:
            card.update({
                "filter_scaling": f"size * W / {REFERENCE_WIDTH}, at least 1 (reference {REFERENCE_BOX}x"
                                  f"{REFERENCE_BOX} box, {REFERENCE_MODE}x{REFERENCE_MODE} mode)",
                "filter_border": "nearest",
                "normalisation": "0.5 (R + box(R)); min-max (+1e-9); x2 - 1; clip [0, 1]",
                "segmentation": f"normalised > {self.threshold}, then mode filter",
                "localisation": "maximum pixel(s) of box(0.5 (R + box(R))); hit if one lies in a GT box (inclusive)",
            })
        return card


def _box(values: np.ndarray, size: int) -> np.ndarray:
    return ndimage.uniform_filter(values.astype(np.float64), size=size, mode="nearest")


def smoothed(relevancy: np.ndarray, protocol: Protocol) -> np.ndarray:
    """R' = 0.5 (R + box(R))."""
    return 0.5 * (relevancy + _box(relevancy, protocol.box_filter))


def normalised(relevancy: np.ndarray, protocol: Protocol) -> np.ndarray:
    """Smoothed, min-max normalised, stretched to the upper half and clipped: (H, W) in [0, 1]."""
    return upper_half(smoothed(relevancy, protocol))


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


def score_map(relevancy: np.ndarray, mask: np.ndarray, boxes, protocol: Protocol) -> tuple[float, bool]:
    """(IoU in percent, localisation hit) of an aggregated (H, W) map under the openhype preset."""
    return iou(segment(relevancy, protocol), mask), hit_any(localisation_peaks(relevancy, protocol), boxes)


# ------------------------------------------------------------------------------- LangSplat's preset
def _cv2_box(values: np.ndarray, size: int) -> np.ndarray:
    import cv2

    kernel = np.ones((size, size), dtype=np.float64) / (size * size)
    return cv2.filter2D(np.ascontiguousarray(values, dtype=np.float32), -1, kernel)


def langsplat_smooth(mask: np.ndarray) -> np.ndarray:
    """LangSplat's 7x7 majority smoothing of a 0/1 mask, its window [i-3, min(i+4, H-1)) x [j-3, min(j+4, W-1))
    as written there (the last row and column never count), ties to 0. Vectorised with an integral image."""
    height, width = mask.shape
    integral = np.zeros((height + 1, width + 1), dtype=np.int64)
    integral[1:, 1:] = mask.astype(np.int64).cumsum(0).cumsum(1)
    rows, cols = np.arange(height), np.arange(width)
    top, bottom = np.maximum(0, rows - 3), np.minimum(rows + 4, height - 1)
    left, right = np.maximum(0, cols - 3), np.minimum(cols + 4, width - 1)
    ones = (integral[bottom][:, right] - integral[top][:, right] - integral[bottom][:, left] + integral[top][:, left])
    area = (bottom - top)[:, None] * (right - left)[None, :]
    return (2 * ones > area).astype(np.uint8)


def score_steps(step_relevancy: np.ndarray, mask: np.ndarray, boxes, protocol: Protocol) -> tuple[float, bool]:
    """(IoU in percent, localisation hit) of per-step maps (H, W, T) under the langsplat preset."""
    relevancy = np.ascontiguousarray(step_relevancy, dtype=np.float32)
    smoothed = np.stack([np.float32(0.5) * (_cv2_box(relevancy[..., t], protocol.box_filter) + relevancy[..., t])
                         for t in range(relevancy.shape[-1])], axis=-1)
    level = int(np.argmax(smoothed.reshape(-1, smoothed.shape[-1]).max(axis=0)))
    output = smoothed[..., level] - smoothed[..., level].min()
    output = output / (output.max() + np.float32(1e-9))
    output = np.clip(output * np.float32(2.0) - np.float32(1.0), 0, 1)
    predicted = langsplat_smooth((output > protocol.threshold).astype(np.uint8))
    union = np.logical_or(mask, predicted).sum()
    score = 0.0 if union == 0 else 100.0 * float(np.logical_and(mask, predicted).sum()) / float(union)
    boxed = np.stack([_cv2_box(relevancy[..., t], protocol.box_filter) for t in range(relevancy.shape[-1])], -1)
    best = int(np.argmax(boxed.reshape(-1, boxed.shape[-1]).max(axis=0)))
    peaks = boxed[..., best] == boxed[..., best].max()
    return score, hit_any(peaks, boxes)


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
