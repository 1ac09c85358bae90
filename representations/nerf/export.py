"""What a NeRF field exports: a point cloud of surface points with their features.

Convention: random rays of every train camera; the expected depth of those with opacity above
`OPACITY_THRESHOLD` is back-projected, the points are subsampled to `max_points`; the feature of a
point is the field's `feature_at` there and its colour the ray's rendered colour divided by its opacity
(a NeRF colour depends on the view direction, so there is no colour of a point alone). Table:
x y z (float32), red green blue (uchar), f_hyp_0..D-1 (float32).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from representations.base import Camera, ExportedPoints, ExportOptions
from representations.nerf.field import NerfField
from representations.ply import FEATURE_PREFIX, vertex_table

# Rays drawn per kept point (some miss the scene or stay below the opacity threshold).
RAYS_PER_POINT = 2
OPACITY_THRESHOLD = 0.5
RAY_CHUNK = 8192


@torch.no_grad()
def surface_points(field: NerfField, cameras: list[Camera], max_points: int,
                   seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """positions (N, 3), colours (N, 3) in [0, 1] and features (N, D) of at most `max_points` surface
    points (see the module docstring). Each camera gets RAYS_PER_POINT * max_points / len(cameras) rays."""
    if not cameras:
        raise ValueError("the scene has no train views to sample surface points from")
    generator = torch.Generator().manual_seed(seed)
    rays_per_view = math.ceil(RAYS_PER_POINT * max_points / len(cameras))
    positions, colours = [], []
    for camera in cameras:
        count = camera.width * camera.height
        pixels = torch.randperm(count, generator=generator)[:min(rays_per_view, count)]
        for chunk in pixels.split(RAY_CHUNK):
            out = field.render(camera, chunk)
            hit = (out.opacity > OPACITY_THRESHOLD).cpu()
            positions.append(camera.points_at_depth(out.depth.cpu()[hit], chunk[hit]))
            colours.append((out.rgb.cpu()[hit] / out.opacity.cpu()[hit].unsqueeze(-1)).clamp(0, 1))
    positions_all, colours_all = torch.cat(positions), torch.cat(colours)
    if len(positions_all) > max_points:
        chosen = torch.randperm(len(positions_all), generator=generator)[:max_points]
        positions_all, colours_all = positions_all[chosen], colours_all[chosen]
    device = field.device
    features = torch.cat([field.feature_at(chunk.to(device)).cpu() for chunk in positions_all.split(RAY_CHUNK)]) \
        if len(positions_all) else torch.zeros(0, field.feature_dim)
    return positions_all.float(), colours_all.float(), features.float()


def export_surface_points(field: NerfField, cameras: list[Camera], options: ExportOptions) -> ExportedPoints:
    """The point cloud of `surface_points` as a PLY table; ValueError when no ray reached the threshold."""
    if options.max_points < 1:
        raise ValueError(f"max_points must be at least 1, got {options.max_points}")
    positions, colours, features = surface_points(field, cameras, options.max_points, options.seed)
    if len(positions) == 0:
        raise ValueError(f"no ray reached opacity {OPACITY_THRESHOLD}; is the field trained?")
    rgb = (colours.numpy().clip(0, 1) * 255 + 0.5).astype(np.uint8)
    columns = {axis: positions[:, index].numpy() for index, axis in enumerate("xyz")}
    columns.update({channel: rgb[:, index] for index, channel in enumerate(("red", "green", "blue"))})
    columns.update({f"{FEATURE_PREFIX}{index}": features[:, index].numpy() for index in range(features.shape[1])})
    table = vertex_table(columns, dtypes={"red": "u1", "green": "u1", "blue": "u1"})
    return ExportedPoints(table, "point_cloud", {
        "points": f"expected depth of random train-view rays with opacity > {OPACITY_THRESHOLD}, back-projected "
                  f"({len(positions)} of at most {options.max_points}, seed {options.seed})",
        "features_of": "the field's feature_at(point) at each surface point",
        "colour": "the ray's rendered colour divided by its opacity",
    }, int(features.shape[1]))
