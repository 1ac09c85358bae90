"""Evaluation label files: LERF-OVS (LangSplat's layout) and ScanNet++ (the OpenHype release's).

Both readers return `LabelledFrame`s (name, image name, label size, prompts with (H, W) bool
masks, a kind and inclusive pixel boxes); both writers take them back to files that read back to
equal frames. Every bad label file raises one `InputError` naming the file and the entry.

Convention: masks are (H, W) bool at the label's own size; boxes are inclusive (x0, y0, x1, y1);
a prompt may have several boxes and localisation is a hit if a peak lies in any (`hit_any`). The
protocol runs at the label's size (`protocol_size`, `resize_relevancy`); `match_frames` maps label
frames to the scene's frame names by image-name stem.

    frames = read_lerf_ovs("lerf_ovs/label/teatime")
    by_scene_frame = match_frames(frames, [f.name for f in scene.split("test")])
"""

from openhype.core.labels.align import frame_size_lookup, match_frames, protocol_size, resize_relevancy
from openhype.core.labels.lerf_ovs import mask_to_polygons, rasterise, read_lerf_ovs, write_lerf_ovs
from openhype.core.labels.scannetpp import read_scannetpp, write_scannetpp
from openhype.core.labels.types import KINDS, LABEL_FORMATS, LabelledFrame, LabelledPrompt, boxes_of, hit_any

__all__ = ["KINDS", "LABEL_FORMATS", "LabelledFrame", "LabelledPrompt", "boxes_of", "frame_size_lookup", "hit_any",
           "mask_to_polygons", "match_frames", "protocol_size", "rasterise", "read_lerf_ovs", "read_scannetpp",
           "resize_relevancy", "write_lerf_ovs", "write_scannetpp"]
