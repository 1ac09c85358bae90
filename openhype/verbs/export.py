"""Export the trained field as a PLY with per-point hyperbolic features (f_hyp_*).

With a splat field: the 3DGS PLY that splat viewers read (INRIA layout), one vertex per Gaussian, plus
f_hyp_0..D-1. With a NeRF field: a point cloud (x y z, red green blue, f_hyp_*) of surface points from
the train views' expected depth. The features are tangent vectors at the origin of the Lorentz model;
the header comments name the curvature (from the auto-encoder checkpoint) and the feature model.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.verbs.common import field_help

    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("out", metavar="OUT.ply", help="output PLY file")
    parser.add_argument("--field", help=field_help("field to export"))
    parser.add_argument("--max-points", type=int, default=50_000,
                        help="fields exported as point clouds (NeRF): the most points to keep (default 50000)")
    parser.add_argument("--seed", type=int, default=0, help="point clouds: seed of the ray sampling (default 0)")


def run(args: argparse.Namespace) -> None:
    from openhype.outputs.export import export_run, ply_path
    from openhype.verbs.common import chosen_kind, open_run

    ply_path(args.out)  # its name and its place, before any work
    store, config = open_run(args)
    with store.lock("export", shared=True):  # train's clean-up keeps away from what it writes
        from representations.base import ExportOptions

        summary = export_run(store, config, args.out, chosen_kind(args, config),
                             ExportOptions(max_points=args.max_points, seed=args.seed,
                                           gaussian_features=config.query.gaussian_features))
        what = "Gaussians" if summary["format"] == "3dgs" else "points"
        print(f"export: {summary['points']} {what} of the {summary['field']} field with {summary['feature_dim']} "
              f"f_hyp_* features; wrote {summary['path']}")
