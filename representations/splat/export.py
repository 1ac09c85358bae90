"""What a splat field exports: its Gaussians as a 3DGS PLY table (INRIA layout + f_hyp_* features)."""

from __future__ import annotations

from representations.base import Camera, ExportedPoints, ExportOptions
from representations.splat.field import SplatField
from representations.splat.ply import splat_table


def export_gaussians(field: SplatField, cameras: list[Camera], options: ExportOptions) -> ExportedPoints:
    """One vertex per Gaussian; the features are the Gaussians' own feature parameters (no sampling:
    `cameras` and `options` are not needed)."""
    gaussians = field.to_gaussians()
    return ExportedPoints(splat_table(gaussians), "3dgs", {"features_of": "each Gaussian (its feature parameters)"},
                          int(gaussians.features.shape[1]))
