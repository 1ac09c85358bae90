"""What a splat field exports: its Gaussians as a 3DGS PLY table (INRIA layout + f_hyp_* features)."""

from __future__ import annotations

from representations.base import Camera, ExportedPoints, ExportOptions
from representations.splat.field import SplatField
from representations.splat.ply import splat_table


def export_gaussians(field: SplatField, cameras: list[Camera], options: ExportOptions) -> ExportedPoints:
    """One vertex per Gaussian (no sampling: `cameras` and `options.max_points` are not needed); the features
    are `options.gaussian_features`: the lifted ones (each Gaussian's weighted mean of the train targets it
    covers) or the learned feature parameters. ValueError when lifted features are asked of a field that
    has none."""
    gaussians = field.to_gaussians(field.per_gaussian_features(options.gaussian_features))
    what = ("each Gaussian (lifted: the weighted mean of the train targets it contributes to)"
            if options.gaussian_features == "lifted" else "each Gaussian (its learned feature parameters)")
    return ExportedPoints(splat_table(gaussians), "3dgs", {"features_of": what}, int(gaussians.features.shape[1]))
