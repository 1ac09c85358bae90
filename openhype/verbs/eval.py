"""Evaluate a trained field on every prompt of every test view; writes RUN/eval/results.json.

The protocol of the authors' release (relevancy against canonical phrases, softmax-weighted aggregation
over 20 geodesic steps, threshold 0.4, box and mode filters scaled to the image width, localisation by
the maximum). results.json holds the protocol card, every prompt's IoU and hit, the summary (overall,
object, part; percent), test PSNR and timings.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("--field", help="field kind to evaluate (default: config field.kind)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from openhype import atomic
    from openhype.pipeline import evaluate_run
    from openhype.verbs.common import open_run, write_resolved_config

    run_state = open_run(args, [f"field.kind={args.field}"] if args.field else [])
    kind = run_state.config.field.kind
    results = evaluate_run(run_state, kind, progress=not args.quiet)[run_state.config.query.aggregation]
    atomic.write_json(run_state.paths.results, results)
    write_resolved_config(run_state.paths, run_state.config)
    summary = results["summary"]
    print(f"eval: {kind} field, {summary['overall']['count']} prompts; "
          f"object mIoU {summary['object']['miou']:.1f} acc {summary['object']['acc']:.1f}; "
          f"part mIoU {summary['part']['miou']:.1f} acc {summary['part']['acc']:.1f}; "
          f"PSNR {results['psnr']:.2f} dB; wrote {run_state.paths.results}")
