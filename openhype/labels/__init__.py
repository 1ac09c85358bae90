"""Evaluation label files: the neutral in-memory form and its alignment with a scene.

Convention: masks are (H, W) bool at the label's own size; boxes are inclusive (x0, y0, x1, y1);
a prompt may have several boxes and localisation is a hit if a peak lies in any (`hit_any`). The
protocol runs at the label's size (`protocol_size`, `resize_relevancy`); `match_frames` maps label
frames to the scene's frame names by image-name stem.
"""

from openhype.labels.align import match_frames, protocol_size, resize_relevancy
from openhype.labels.types import KINDS, LabelledFrame, LabelledPrompt, boxes_of, hit_any

__all__ = ["KINDS", "LabelledFrame", "LabelledPrompt", "boxes_of", "hit_any", "match_frames", "protocol_size",
           "resize_relevancy"]
