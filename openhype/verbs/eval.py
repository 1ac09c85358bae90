"""Evaluate a trained field on every prompt of every test view; writes RUN/eval/KIND/results.json.

With --labels DIR --format lerf-ovs|scannetpp the prompts come from label files of those formats (LERF-OVS
as LangSplat labelled it; the OpenHype release's ScanNet++ benchmark), matched to the scene's frames by
image name and scored at the labels' own size; results go to RUN/eval/KIND/results-FORMAT-PROTOCOL-LABELS.json
(LABELS the label folder's name, so each folder keeps its own results).
--protocol langsplat scores as LangSplat's LERF-OVS evaluation does (unscaled filters, the step chosen by
its highest smoothed relevancy); --negatives chooses where the canonical phrases enter.

The protocol of the authors' release (relevancy against canonical phrases, softmax-weighted aggregation
over 20 geodesic steps, threshold 0.4, box and mode filters scaled to the image width, localisation by
the maximum). results.json holds the protocol card, every prompt's IoU and hit, the summary (overall,
object, part; percent), test PSNR, timings and the artifacts it was computed from. Each field (and the
2D baseline, --field 2d-baseline) has its own results; evaluating one never replaces another's.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.core.config import QueryConfig
    from openhype.core.labels import LABEL_FORMATS
    from openhype.verbs.common import field_help
    from representations.settings import choices

    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("--field", help=field_help("field to evaluate, or 2d-baseline"))
    parser.add_argument("--labels", metavar="DIR", help="evaluate on these label files instead of the scene's own "
                        "annotations (frames matched by image name)")
    parser.add_argument("--format", choices=LABEL_FORMATS, help="the label files' format (with --labels)")
    parser.add_argument("--protocol", choices=choices(QueryConfig, "protocol"),
                        help="protocol preset (default: config query.protocol, openhype)")
    parser.add_argument("--negatives", choices=choices(QueryConfig, "negatives"),
                        help="where the canonical phrases enter (default: config query.negatives, stepwise)")
    parser.add_argument("--3d", dest="three_d", action="store_true",
                        help="also the 3D metric (splat fields on synthetic scenes): the Gaussians each prompt "
                             "selects against the ones on its surface, under results.json's '3d' key")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.core.errors import InputError
    from openhype.core.run_store import BASELINE_2D
    from openhype.verbs.common import chosen_kind, open_run

    if (args.labels is None) != (args.format is None):
        raise InputError("--labels and --format go together")
    flags = [f"query.protocol={args.protocol}"] if args.protocol else []
    flags += [f"query.negatives={args.negatives}"] if args.negatives else []
    store, config = open_run(args, flags)  # these flags choose how to score; they change no setting of the run
    with store.lock("eval", shared=True):  # train's clean-up keeps away from what it writes
        kind = BASELINE_2D if args.field == BASELINE_2D else chosen_kind(args, config)
        from openhype.outputs.evaluation import evaluate_baseline_2d, evaluate_field, labelled_views, suite_name
        from openhype.outputs.walk_fidelity import walks_line

        views = labelled_views(store.scene(), Path(args.labels), args.format) if args.labels else None
        suite = None
        if args.labels:
            suite = suite_name(args.format, config.query, Path(args.labels),
                               lambda name: store.results_label_folder(kind, name))
        from openhype.core.atomic import check_writable

        check_writable(store.results_file(kind, suite))  # a read-only run answers before minutes of scoring
        if kind == BASELINE_2D:
            results = evaluate_baseline_2d(store, config, progress=not args.quiet, views=views)
        else:
            results = evaluate_field(store, config, kind, progress=not args.quiet, views=views)
        results = results[config.query.aggregation]
        if args.labels:
            results["labels"] = {"folder": str(Path(args.labels).resolve()), "format": args.format,
                                 "frames": len(views)}
        if args.three_d:
            from openhype.outputs.evaluation3d import evaluate_3d

            results["3d"] = evaluate_3d(store, config, kind)
        path = store.save_results(kind, results, suite)
        summary = results["summary"]
        psnr = "" if results["psnr"] is None else f"PSNR {results['psnr']:.2f} dB; "
        print(f"eval: {kind}, {summary['overall']['count']} prompts; "
              f"object mIoU {summary['object']['miou']:.1f} acc {summary['object']['acc']:.1f}; "
              f"part mIoU {summary['part']['miou']:.1f} acc {summary['part']['acc']:.1f}; {psnr}wrote {path}")
        if results.get("walks"):
            print(f"eval: {walks_line(results['walks'])}")
        if args.three_d:
            three_d, opaque, visible = results["3d"]["summary"], results["3d"]["opaque"], results["3d"]["visible"]
            print(f"eval: 3D ({results['3d']['features']} features of the Gaussians): object mIoU "
                  f"{three_d['object']['miou']:.1f}, part mIoU {three_d['part']['miou']:.1f} over "
                  f"{results['3d']['gaussians']} Gaussians; {opaque['summary']['object']['miou']:.1f} / "
                  f"{opaque['summary']['part']['miou']:.1f} over the {opaque['gaussians']} of opacity > 0.1; "
                  f"{visible['summary']['object']['miou']:.1f} / {visible['summary']['part']['miou']:.1f} over the "
                  f"{visible['gaussians']} visible in a train view (largest alpha * T >= 1/255)")
            walks = walks_line(results['3d']['walks'], 'Gaussians on objects', 'room Gaussians and floaters')
            print(f"eval: 3D {walks}")
