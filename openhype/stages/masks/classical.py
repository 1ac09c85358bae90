"""A weight-free multi-granularity segmenter: superpixels merged hierarchically by colour.

Procedure: Felzenszwalb-Huttenlocher superpixels on the image (scikit-image), then repeated
region-adjacency-graph merging (`skimage.graph.merge_hierarchical` on mean-colour distances) with an
increasing list of colour thresholds. Each stage starts from the previous stage's labels, so every
region of a coarser level is a union of regions of the finer one: the levels are nested by
construction. Every region of every level (including the superpixels) becomes one mask; regions
smaller than `min_pixels` are left out and identical regions repeated across levels are removed here
(the containment tree would drop them as duplicates anyway). Colours are in [0, 1] RGB.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from openhype.stages.masks.base import MaskGenerator, MaskSet, check_image, drop_small


def _merge_mean_color(graph: Any, source: int, destination: int) -> None:
    """merge_hierarchical callback: pool the colour statistics of `source` into `destination`."""
    node = graph.nodes[destination]
    node["total color"] += graph.nodes[source]["total color"]
    node["pixel count"] += graph.nodes[source]["pixel count"]
    node["mean color"] = node["total color"] / node["pixel count"]


def _weight_mean_color(graph: Any, source: int, neighbor: int, destination: int) -> dict[str, float]:
    """merge_hierarchical callback: the new edge weight is the distance of the mean colours."""
    difference = graph.nodes[destination]["mean color"] - graph.nodes[neighbor]["mean color"]
    return {"weight": float(np.linalg.norm(difference))}


def merge_levels(image: np.ndarray, labels: np.ndarray, thresholds: tuple[float, ...]) -> list[np.ndarray]:
    """Nested label maps: `labels` (H, W) int, then one coarser map per threshold (ascending).

    image: (H, W, 3) float in [0, 1]. Returns [labels, level_1, ..., level_T], each (H, W) int.
    """
    from skimage import graph as skgraph

    levels = [labels]
    current = labels
    for threshold in sorted(thresholds):
        if current.max() == current.min():
            break  # one region left: nothing more to merge
        rag = skgraph.rag_mean_color(image, current, mode="distance")
        current = skgraph.merge_hierarchical(
            current, rag, thresh=threshold, rag_copy=False, in_place_merge=True,
            merge_func=_merge_mean_color, weight_func=_weight_mean_color)
        levels.append(current)
    return levels


def masks_from_label_maps(label_maps: list[np.ndarray]) -> np.ndarray:
    """Every region of every label map as a mask, each distinct region once: (N, H, W) bool."""
    seen: set[bytes] = set()
    masks = []
    for labels in label_maps:
        for value in np.unique(labels):
            mask = labels == value
            key = np.packbits(mask).tobytes()
            if key not in seen:
                seen.add(key)
                masks.append(mask)
    shape = label_maps[0].shape
    return np.stack(masks) if masks else np.zeros((0, *shape), dtype=bool)


class ClassicalMasks(MaskGenerator):
    """Felzenszwalb superpixels + hierarchical colour merging (no weights)."""

    name = "classical"

    def __init__(self, min_pixels: int = 20, scale: float = 100.0, sigma: float = 0.5,
                 superpixel_min_size: int = 20,
                 thresholds: tuple[float, ...] = (0.04, 0.08, 0.15, 0.3)) -> None:
        self.min_pixels = int(min_pixels)
        self.scale = float(scale)
        self.sigma = float(sigma)
        self.superpixel_min_size = int(superpixel_min_size)
        self.thresholds = tuple(float(t) for t in thresholds)

    def settings(self) -> dict[str, Any]:
        return {"name": self.name, "min_pixels": self.min_pixels, "scale": self.scale,
                "sigma": self.sigma, "superpixel_min_size": self.superpixel_min_size,
                "thresholds": list(self.thresholds)}

    def label_maps(self, image: np.ndarray) -> list[np.ndarray]:
        """(H, W, 3) uint8 -> nested (H, W) int label maps, finest first."""
        from skimage.segmentation import felzenszwalb

        pixels = check_image(image).astype(np.float64) / 255.0
        superpixels = felzenszwalb(pixels, scale=self.scale, sigma=self.sigma,
                                   min_size=self.superpixel_min_size)
        return merge_levels(pixels, superpixels, self.thresholds)

    def generate(self, image: np.ndarray, frame: Any = None) -> MaskSet:
        masks = masks_from_label_maps(self.label_maps(image))
        return drop_small(MaskSet(masks=masks), self.min_pixels)
