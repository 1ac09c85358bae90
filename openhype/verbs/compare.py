"""Compare fields (and ablations, and the 2D baseline) on one scene: OUT/compare.md and OUT/compare.json.

The preprocessing and the auto-encoder are computed once per seed and shared by every row. Rows: each field
with the configured method; --ablations adds supervision ablations, retrained per field (the paper's NeRF-
supervision rows: clip = the field renders the mask's encoder feature, MSE, no traversal; hyp-tangent = the
mask's own latent, tangent MSE; hyperbolic = own latent, geodesic loss; extrapolated-geodesic = the paper's
method; and extrapolated-tangent-mse (every view's own targets), matched-consensus (the masks' features merged
across the views through the field's depth, then encoded: the default), target-consensus (the targets merged
instead), angle-norm, geodesic-at-radius, geodesic-loss (the default with the paper's geodesic loss in place
of the tangent MSE), area-consensus (the default with the matched masks weighted by their pixels), full-res-
matching (the default with the views matched at full resolution), all-pairs-matching (the previous default: every
view matched against every other, not its nearest, and each mask averaged with its direct matches, not its
track), gaussian-anchor (fields with Gaussians: each
Gaussian's own feature anchored to the targets it covers)), pixel-path / gaussian-path (the same field queried
by decoding every pixel, or on its Gaussians: decoded once, relevancy composited; the default,
query.path=auto, takes the Gaussians of a field that has them) and max / mean / sum aggregation (same fields,
other aggregation). Rows of fields with Gaussians on a synthetic scene also give the 3D metric of their lifted
and learned per-Gaussian features. The 2D baseline applies the same masks, encoder and auto-encoder directly
to the test views (no 3D field). Each row names the paper's row it corresponds to. --seeds N repeats
everything with N seeds, each drawing every source of randomness (the label encoder's noise, the auto-encoder,
the field), and reports mean ± std.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", metavar="SCENE", help="scene folder (synthetic: it has prompt annotations)")
    parser.add_argument("out", metavar="OUT", help="output folder")
    parser.add_argument("--fields", default="splat,nerf", help="comma-separated field kinds (default splat,nerf)")
    parser.add_argument("--ablations", default="",
                        help="comma-separated: clip, hyp-tangent, hyperbolic, extrapolated-geodesic, "
                             "extrapolated-tangent-mse, matched-consensus, target-consensus, angle-norm, "
                             "geodesic-at-radius, geodesic-loss, area-consensus, full-res-matching, "
                             "all-pairs-matching, "
                             "gaussian-anchor, pixel-path, gaussian-path, max, mean, sum, "
                             "ae-boundary-all, ae-track-copies "
                             "(default none; the ae- rows train an auto-encoder of their own)")
    parser.add_argument("--no-baseline", action="store_true", help="leave out the 2D baseline row")
    parser.add_argument("--seeds", type=int, default=1,
                        help="seeds, each drawing the label noise, the auto-encoder and the field (default 1)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.studies.compare import run_compare
    from openhype.verbs.common import resolve_config

    out = Path(args.out)
    config = resolve_config(args)
    fields = [f.strip() for f in args.fields.split(",") if f.strip()]
    ablations = [a.strip() for a in args.ablations.split(",") if a.strip()]
    table = run_compare(Path(args.scene), out, config, fields, ablations, baseline=not args.no_baseline,
                        seeds=args.seeds, progress=not args.quiet)
    print((out / "compare.md").read_text())
    print(f"compare: {len(table['rows'])} rows over {args.seeds} seed(s); wrote {out / 'compare.md'} and "
          f"{out / 'compare.json'}")
