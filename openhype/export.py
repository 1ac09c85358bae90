"""Export a trained field as a PLY file with per-point hyperbolic features.

Convention: the features `f_hyp_0..f_hyp_{D-1}` (float32) are what the field composites per pixel:
tangent vectors at the origin of the Lorentz model with curvature -c, c read from the run's
auto-encoder checkpoint; `hyperbolic.lorentz.expmap0` maps them onto the hyperboloid and the run's
auto-encoder decodes them into the feature model's space. Metadata goes into header comment lines
`comment openhype <key>=<value>` (ASCII; viewers ignore them).

- splat: the 3DGS PLY of `representations.splat.ply` (INRIA layout x..rot_3, then f_hyp_*), one vertex
  per Gaussian; f_hyp_* are the Gaussians' feature parameters.
- any other field (nerf): a point cloud PLY `x y z red green blue f_hyp_*` of surface points: random
  rays of every train view, the expected depth of those with opacity > 0.5 back-projected, subsampled
  to `max_points`; the feature is the field's `feature_at` at the point, the colour the ray's rendered
  colour divided by its opacity (a NeRF colour depends on the view direction, so there is no colour of
  a point alone).
Writes are atomic; bad input raises `InputError` before anything is written.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hyperbolic import lorentz
from openhype import atomic
from openhype.errors import InputError

# Default size of a NeRF point cloud: enough to see every object, small enough for any viewer.
DEFAULT_MAX_POINTS = 50_000
# Rays drawn per kept point (some miss the scene or stay below the opacity threshold).
RAYS_PER_POINT = 2
OPACITY_THRESHOLD = 0.5
RAY_CHUNK = 8192

COMMENT_PREFIX = "openhype "  # the same as representations.splat.ply
FEATURE_PREFIX = "f_hyp_"


@dataclasses.dataclass
class SurfacePoints:
    """positions (N, 3) world; colours (N, 3) float in [0, 1]; features (N, D) tangent vectors."""

    positions: torch.Tensor
    colours: torch.Tensor
    features: torch.Tensor


def _ascii(value: Any) -> str:
    """Header comments must be one ASCII line (encoder names carry e.g. a sigma)."""
    return str(value).replace("\n", " ").replace("\r", " ").encode("ascii", "backslashreplace").decode()


def feature_comments(run, kind: str) -> dict[str, str]:
    """The header comments every export carries: what the features are and how to decode them."""
    curvature = run.autoencoder.curvature
    return {
        "field": kind,
        "features": "f_hyp_* = tangent vectors at the origin of the Lorentz model (curvature -c); "
                    "expmap0 maps them to the hyperboloid",
        "curvature": f"{curvature:g}",
        "curvature_source": _ascii(run.paths.autoencoder_checkpoint),
        "boundary_radius": f"{lorentz.BOUNDARY_RADIUS / math.sqrt(curvature):.6f}",
        "feature_model": _ascii(run.mask_data.encoder_name),
        "decoder": "the auto-encoder of curvature_source decodes expmap0(f_hyp) into feature_model space",
    }


def check_output_path(out: str | Path) -> Path:
    out = Path(out)
    if out.suffix.lower() != ".ply":
        raise InputError(f"{out}: the output must be a .ply file")
    if out.is_dir():
        raise InputError(f"{out}: is a directory")
    return out


@torch.no_grad()
def surface_points(field, cameras: list, max_points: int, seed: int = 0) -> SurfacePoints:
    """Surface points of a ray-rendered field (see the module docstring), at most `max_points`.

    Each camera gets `RAYS_PER_POINT * max_points / len(cameras)` random rays (at most all its pixels).
    """
    if not cameras:
        raise InputError("export: the scene has no train views to sample surface points from")
    generator = torch.Generator().manual_seed(seed)
    rays_per_view = math.ceil(RAYS_PER_POINT * max_points / len(cameras))
    positions, colours, pixels_kept = [], [], []
    for camera in cameras:
        count = camera.width * camera.height
        pixels = torch.randperm(count, generator=generator)[:min(rays_per_view, count)]
        for chunk in pixels.split(RAY_CHUNK):
            out = field.render(camera, chunk)
            hit = out.opacity > OPACITY_THRESHOLD
            origins, directions = camera.rays(chunk[hit])
            # the field's depth is the distance along the unit ray direction
            positions.append(origins + directions * out.depth[hit].unsqueeze(-1).to(origins))
            colours.append((out.rgb[hit] / out.opacity[hit].unsqueeze(-1)).clamp(0, 1))
            pixels_kept.append(int(hit.sum()))
    positions_all, colours_all = torch.cat(positions), torch.cat(colours)
    if len(positions_all) > max_points:
        chosen = torch.randperm(len(positions_all), generator=generator)[:max_points]
        positions_all, colours_all = positions_all[chosen], colours_all[chosen]
    features = torch.cat([field.feature_at(chunk) for chunk in positions_all.split(RAY_CHUNK)]) \
        if len(positions_all) else torch.zeros(0, field.feature_dim)
    return SurfacePoints(positions_all.float(), colours_all.float(), features.float())


def write_point_cloud_ply(path: str | Path, points: SurfacePoints, comments: dict[str, str]) -> None:
    """Binary little-endian PLY, one `vertex` element: x y z (float32), red green blue (uchar),
    f_hyp_0..D-1 (float32); `comments` as `openhype key=value` lines. Atomic."""
    from plyfile import PlyData, PlyElement

    positions = points.positions.numpy().astype(np.float32)
    features = points.features.numpy().astype(np.float32)
    if not (np.isfinite(positions).all() and np.isfinite(features).all()):
        raise ValueError("refusing to write points with NaN or infinite values")
    fields = [(axis, "<f4") for axis in "xyz"] + [(c, "u1") for c in ("red", "green", "blue")]
    fields += [(f"{FEATURE_PREFIX}{i}", "<f4") for i in range(features.shape[1])]
    records = np.empty(len(positions), dtype=fields)
    for index, axis in enumerate("xyz"):
        records[axis] = positions[:, index]
    colours = (points.colours.numpy().clip(0, 1) * 255 + 0.5).astype(np.uint8)
    for index, channel in enumerate(("red", "green", "blue")):
        records[channel] = colours[:, index]
    for index in range(features.shape[1]):
        records[f"{FEATURE_PREFIX}{index}"] = features[:, index]
    data = PlyData([PlyElement.describe(records, "vertex")], text=False, byte_order="<",
                   comments=[f"{COMMENT_PREFIX}{key}={_ascii(value)}" for key, value in comments.items()])
    with atomic.atomic_path(path) as temporary:
        data.write(str(temporary))


def export_run(run, out: str | Path, kind: str, max_points: int = DEFAULT_MAX_POINTS, seed: int = 0) -> dict[str, Any]:
    """Write the trained field `kind` of `run` to `out` (.ply); returns a summary dict
    (path, field, format, points, feature_dim)."""
    from openhype.pipeline import load_trained_field

    out = check_output_path(out)
    if max_points < 1:
        raise InputError(f"--max-points: must be at least 1, got {max_points}")
    field = load_trained_field(run, kind)
    comments = feature_comments(run, kind)
    if kind == "splat":
        from representations.splat.ply import write_splat_ply

        gaussians = field.to_gaussians()
        write_splat_ply(out, gaussians, {**comments, "format": "3dgs",
                                         "features_of": "each Gaussian (its feature parameters)"})
        return {"path": str(out), "field": kind, "format": "3dgs", "points": len(gaussians),
                "feature_dim": int(gaussians.features.shape[1])}
    if not hasattr(field, "feature_at"):
        raise InputError(f"--field {kind}: this field has no feature_at(points); only splat and nerf export")
    cameras = [frame.camera for frame in run.scene.split("train")]
    points = surface_points(field, cameras, max_points, seed)
    if len(points.positions) == 0:
        raise InputError(f"{run.paths.field(kind)}: no ray reached opacity {OPACITY_THRESHOLD}; "
                         "is the field trained?")
    write_point_cloud_ply(out, points, {
        **comments, "format": "point_cloud",
        "points": f"expected depth of random train-view rays with opacity > {OPACITY_THRESHOLD}, back-projected "
                  f"({len(points.positions)} of at most {max_points}, seed {seed})",
        "features_of": "the field's feature_at(point) at each surface point",
        "colour": "the ray's rendered colour divided by its opacity",
    })
    return {"path": str(out), "field": kind, "format": "point_cloud", "points": len(points.positions),
            "feature_dim": int(points.features.shape[1])}
