"""Evaluate a trained field on every prompt of every test view; writes RUN/eval/KIND/results.json.

The protocol of the authors' release (relevancy against canonical phrases, softmax-weighted aggregation
over 20 geodesic steps, threshold 0.4, box and mode filters scaled to the image width, localisation by
the maximum). results.json holds the protocol card, every prompt's IoU and hit, the summary (overall,
object, part; percent), test PSNR, timings and the artifacts it was computed from. Each field (and the
2D baseline, --field 2d-baseline) has its own results; evaluating one never replaces another's.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.verbs.common import field_help

    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("--field", help=field_help("field to evaluate, or 2d-baseline"))
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from openhype.run_store import BASELINE_2D
    from openhype.verbs.common import chosen_kind, open_run

    store, config = open_run(args)
    from openhype.evaluation import evaluate_baseline_2d, evaluate_field

    if args.field == BASELINE_2D:
        kind, results = BASELINE_2D, evaluate_baseline_2d(store, config, progress=not args.quiet)
    else:
        kind = chosen_kind(args, config)
        results = evaluate_field(store, config, kind, progress=not args.quiet)
    results = results[config.query.aggregation]
    path = store.save_results(kind, results)
    summary = results["summary"]
    psnr = "" if results["psnr"] is None else f"PSNR {results['psnr']:.2f} dB; "
    print(f"eval: {kind}, {summary['overall']['count']} prompts; "
          f"object mIoU {summary['object']['miou']:.1f} acc {summary['object']['acc']:.1f}; "
          f"part mIoU {summary['part']['miou']:.1f} acc {summary['part']['acc']:.1f}; {psnr}wrote {path}")
