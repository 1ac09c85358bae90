"""What a perfect field would score under the evaluation protocol, with a run's own auto-encoder: each region's
train-view encoder features averaged (over every train mask of that region), encoded and extrapolated (the
target the consensus of features aims at), filled into the ground-truth masks of the test views
(`rendered_ceiling`), given to the labelled surface points (`three_d_ceiling`) and walked (`walk_ceiling`).
Used by `benchmarks.bench_ceiling`, `benchmarks.bench_layouts` and the auto-encoder's known-bad-draw test.
Needs a synthetic scene with ground-truth masks (`preprocess.masks=gt`).
"""

from __future__ import annotations

import numpy as np
import torch

from openhype.core.config import Config
from openhype.core.errors import InputError
from openhype.core.latents import encode_masks
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation import ViewMaps, evaluate_views
from openhype.outputs.evaluation3d import CUT_SHARE, ground_truth_points, scene_prompts, score_gaussians
from openhype.outputs.walk_fidelity import walk_fidelity
from openhype.query.engine import engine_for
from openhype.query.gaussians import decode_gaussians, gaussian_relevancies


def region_targets(store: RunStore, root_target: str = "extrapolated") -> dict[tuple[str, int], torch.Tensor]:
    """(level, region id) -> (D,) the target of the region's mean train feature; under `root_target = origin`
    (`train.root_target`) a region whose train masks are all their views' roots at the origin."""
    mask_data = store.mask_data(splits=("train",))
    features = torch.from_numpy(mask_data.train_features()).double()
    keys = [(str(level), int(region)) for record in mask_data.train
            for level, region in zip(record.levels, record.region_ids)]
    groups: dict[tuple[str, int], list[int]] = {}
    for row, key in enumerate(keys):
        if key[0] != "unknown":
            groups.setdefault(key, []).append(row)
    if not groups:
        raise InputError(f"{store.preprocess_dir}: the masks carry no region ids (needs preprocess.masks=gt)")
    order = sorted(groups)
    means = torch.stack([torch.nn.functional.normalize(features[groups[key]], dim=-1).mean(0) for key in order])
    _, _, targets = encode_masks(store.autoencoder(), means.float())
    if root_target == "origin":
        roots = mask_data.train_view_roots()
        targets[torch.tensor([bool(roots[groups[key]].all()) for key in order])] = 0
    return dict(zip(order, targets))


def ceiling_maps(store: RunStore, targets: dict):
    """frame -> (H, W, D) the perfect field's tangent map: each test pixel its smallest ground-truth mask's
    region target."""
    records = {record.name: record for record in store.mask_data(splits=("test",)).test}
    model = store.autoencoder()

    def tangent_map(frame) -> torch.Tensor:
        record = records[frame.name]
        height, width = record.mask_shape[1:]
        _, _, own = encode_masks(model, torch.from_numpy(record.features).float())
        table = torch.stack([targets.get((str(level), int(region)), own[k])
                             for k, (level, region) in enumerate(zip(record.levels, record.region_ids))])
        smallest = torch.from_numpy(record.smallest_covering())
        filled = torch.zeros(height, width, table.shape[1])
        filled[smallest >= 0] = table[smallest[smallest >= 0]]
        return filled

    return tangent_map


def rendered_ceiling(store: RunStore, config: Config, targets: dict) -> dict:
    tangent_map = ceiling_maps(store, targets)
    return evaluate_views(store, config, "ceiling", lambda frame: ViewMaps(tangent_map(frame), None, 0.0),
                          (config.query.aggregation,), made_from={}, extra={}, progress=True)[config.query.aggregation]


def walk_ceiling(store: RunStore, config: Config, targets: dict) -> dict:
    """The walk fidelity of the perfect field's pixels (`openhype.outputs.walk_fidelity`)."""
    tangent_map = ceiling_maps(store, targets)

    def tangents_of(frame, pixels: torch.Tensor) -> torch.Tensor:
        filled = tangent_map(frame)
        return filled.reshape(-1, filled.shape[-1])[pixels]

    return walk_fidelity(store.scene(), engine_for(store, config.query), tangents_of)


def three_d_ceiling(store: RunStore, config: Config, targets: dict) -> dict:
    scene = store.scene()
    surface = ground_truth_points(scene)
    room = targets.get(("room", 0))
    dim = next(iter(targets.values())).shape[0]
    count = len(surface.positions)
    features = torch.zeros(count, dim) if room is None else room.expand(count, -1).clone()
    for ids, level in ((surface.object_ids, "object"), (surface.part_ids, "part")):  # parts overwrite objects
        for region in np.unique(ids[ids > 0]):
            if (level, int(region)) in targets:
                features[torch.from_numpy(ids == region)] = targets[(level, int(region))]
    engine = engine_for(store, config.query)
    prompts = scene_prompts(scene)
    relevancies = gaussian_relevancies(engine, decode_gaussians(engine, features),
                                       [label for label, _, _ in prompts]).cpu()
    scored = score_gaussians(relevancies, prompts, surface.object_ids, surface.part_ids, config.query.threshold)
    scored["points"] = len(surface.positions)
    scored["cut"] = CUT_SHARE
    return scored
