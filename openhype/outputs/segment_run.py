"""`openhype segment`: a run's Gaussians segmented into a labelled part -> object tree, written to a folder.

Convention: OUT (default RUN/segments) receives `tree.json` ({"nodes": [{"id", "parent", "level" (0 =
coarsest), "segment", "gaussians" (indices in the order of `openhype export`'s PLY), "labels": [[phrase,
score], ...]}], with the level rules, the geodesic steps that name each level, the counts, and on
synthetic scenes the metric of the tree, with the share of regions its labels name, and of the
geometry-only baseline), `segments.ply` (the export's 3DGS PLY with one int property per level,
`segment_0`, `segment_1`; -1 where a Gaussian is in no segment) and `segments.png` (a test view's render
beside its segments at each level, and the tree: `pictures.write_segments_picture`). The segmentation and
the metric are `openhype.outputs.segments`'; each file is written atomically. `load_segments` reads the tree
back (the viewer's Segments control).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from openhype.core import atomic
from openhype.core.config import Config
from openhype.core.errors import InputError
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation3d import OPAQUE, gaussian_truth
from openhype.outputs.export import feature_comments, write_exported_ply
from openhype.outputs.pictures import write_segments_picture
from openhype.outputs.segments import (
    PART_DIMS,
    SegmentLevels,
    label_nodes,
    level_cuts,
    level_span,
    naming_metric,
    parts_per_parent,
    segment_by_geometry,
    segment_metric,
    segment_tree,
    tree_nodes,
)
from openhype.outputs.walks import scene_phrases
from openhype.query.engine import engine_for, renders_language
from openhype.query.gaussians import cached_decoded_gaussians, gaussian_relevancies
from openhype.stages.lifting import gaussian_features
from representations.base import has_gaussians
from representations.sh import sh0_to_rgb


def segment_run(store: RunStore, config: Config, kind: str, phrases: list[str], out: Path) -> dict[str, Any]:
    """Segment field `kind`'s Gaussians, label the segments with `phrases` (after the scene's own labels),
    write OUT's three files; returns tree.json's content."""
    from representations.splat.ply import splat_table

    started = time.perf_counter()
    engine = engine_for(store, config.query)
    field = store.load_field(kind, engine.device)
    if not has_gaussians(field):
        raise InputError(f"--field {kind}: the {kind} field has no Gaussians to segment")
    if renders_language(store, kind):
        raise InputError(f"--field {kind}: the field renders encoder features (train.target=clip), not latents")
    features = gaussian_features(field, config.query.gaussian_features, str(store.field_dir(kind)))
    splat = field.to_gaussians(features)
    cuts, parts = run_levels(store)
    levels = segment_tree(features, torch.sigmoid(splat.opacity_logits), cuts[0], parts, OPAQUE)
    nodes = tree_nodes(levels)
    scene = store.scene()
    phrases = scene_phrases(scene, phrases)
    spans = [level_span(level, len(levels.segments), engine.config.steps) for level in range(len(levels.segments))]
    if phrases:
        gaussians = cached_decoded_gaussians(store, kind, field, engine)
        for level, span in enumerate(spans):  # one level's (M, N) relevancies at a time
            label_nodes(nodes, {level: gaussian_relevancies(engine, gaussians, phrases, span=span).cpu()}, phrases)
    else:
        for node in nodes:
            node["labels"] = []
    tree: dict[str, Any] = {
        "nodes": nodes, "field": kind, "features": config.query.gaussian_features, "gaussians": len(splat),
        "counted": int(levels.counted.sum()), "counted_rule": f"a feature and opacity > {OPAQUE}",
        "cuts": {"level_0": cuts[0], "rule": "cosine distance: the median between sibling train masks' targets"},
        "parts": {"per_segment": parts, "dims": PART_DIMS,
                  "rule": "k-means of each level-0 segment's whitened feature directions into the median number "
                          "of children of a train mask with children"},
        "segments": levels.counts, "phrases": phrases,
        "label_steps": {f"level_{level}": list(span) for level, span in enumerate(spans)},
        "made_from": {"field": store.current_field_stamp(kind).digest}}
    if scene.synthetic is not None:
        tree.update(_metrics(scene, splat, levels, nodes))
    tree["seconds"] = time.perf_counter() - started
    table = splat_table(splat, {f"segment_{level}": segments.astype("<i4")
                                                  for level, segments in enumerate(levels.segments)})
    comments = {**feature_comments(store, kind, kind), "format": "3dgs",
                "segments": "segment_L: the segment of level L (0 = coarsest; -1: none); tree.json names them"}
    write_exported_ply(out / "segments.ply", table, comments)
    del table  # 0.4 KB a Gaussian, not held while the picture renders
    atomic.write_json(out / "tree.json", tree)
    write_segments_picture(out / "segments.png", field, engine.device, scene, levels, nodes)
    return tree


def run_levels(store: RunStore) -> tuple[list[float], int]:
    """What the run's train masks set: the dendrogram heights [sibling cut, child-parent cut]
    (`segments.level_cuts` of their targets) and the parts per segment (`segments.parts_per_parent`)."""
    latents, mask_data = store.latents(), store.mask_data(splits=("train",))
    parents_of = [list(record.tree.parents) for record in mask_data.train]
    return level_cuts(latents.targets, parents_of, latents.offsets), parts_per_parent(parents_of)


def _metrics(scene, gaussians, levels: SegmentLevels, nodes: list[dict[str, Any]]) -> dict[str, Any]:
    object_ids, part_ids, object_of_part = gaussian_truth(scene, gaussians)
    colours = sh0_to_rgb(gaussians.sh0[:, 0, :].double()).numpy()
    baseline = segment_by_geometry(gaussians.means.double().numpy(), colours, levels.counted, levels.counts)
    metric = segment_metric(levels, object_ids, part_ids, object_of_part)
    names = [{o.id: o.label for o in scene.synthetic.objects}, {p.id: p.label for p in scene.synthetic.parts}]
    objects_named, parts_named = naming_metric(levels, nodes, [object_ids, part_ids], names)
    metric["named"] = {"objects": objects_named, "parts": parts_named}
    return {"metric": metric, "geometry_baseline": segment_metric(baseline, object_ids, part_ids, object_of_part)}


@dataclasses.dataclass
class LoadedSegments:
    """A written tree read back: per level (N,) segment ids (-1: none), and the nodes by (level, segment)."""

    levels: list[np.ndarray]
    nodes: dict[tuple[int, int], dict[str, Any]]
    path: Path


def load_segments(folder: Path, gaussians: int, field_digest: str | None = None) -> LoadedSegments | None:
    """The tree of FOLDER/tree.json for a field of `gaussians` Gaussians (and, given, of that stamp digest);
    None when there is no tree or it was made for another field (then it is stale). A damaged file is bad
    input naming it."""
    path = Path(folder) / "tree.json"
    if not path.exists():
        return None
    try:
        tree = json.loads(path.read_text())
        nodes = {(int(n["level"]), int(n["segment"])): n for n in tree["nodes"]}
        count = int(tree["gaussians"])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise InputError(f"{path}: not a segment tree of `openhype segment` ({error}); run it again") from None
    made_from = (tree.get("made_from") or {}).get("field")
    if count != gaussians or (field_digest is not None and made_from not in (None, field_digest)):
        return None
    depth = 1 + max((level for level, _ in nodes), default=-1)
    levels = [np.full(count, -1, dtype=np.int64) for _ in range(depth)]
    for (level, segment), node in nodes.items():
        members = np.asarray(node["gaussians"], dtype=np.int64)
        if members.size and (members.min() < 0 or members.max() >= count):
            raise InputError(f"{path}: node {node.get('id')} names Gaussians outside 0..{count - 1}")
        levels[level][members] = segment
    return LoadedSegments(levels, nodes, path)
