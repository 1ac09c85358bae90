"""Answer a text prompt on one test view: writes a relevancy picture.

Renders test view K with the trained field, walks every pixel's geodesic to the origin, decodes each
step, scores it against the prompt and aggregates (softmax by default). The PNG shows the render, the
relevancy heat map over it (min-max scaled) and the predicted mask of the evaluation protocol.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("prompt", metavar="PROMPT", help='text prompt, e.g. "legs of the red chair"')
    parser.add_argument("--view", type=int, default=0, help="index of the test view (default 0)")
    parser.add_argument("--field", help="field kind (default: config field.kind)")
    parser.add_argument("--out", default=None, help="output PNG (default RUN/pictures/query-VIEW-PROMPT.png)")


def run(args: argparse.Namespace) -> None:
    import re
    from pathlib import Path

    import numpy as np

    from openhype.evaluation import Protocol, segment
    from openhype.pictures import overlay, side_by_side, write_png
    from openhype.pipeline import load_trained_field, query_view
    from openhype.verbs.common import open_run, test_frame

    if not args.prompt.strip():
        from openhype.errors import InputError

        raise InputError("PROMPT is empty")
    run_state = open_run(args, [f"field.kind={args.field}"] if args.field else [])
    frame = test_frame(run_state, args.view)
    field = load_trained_field(run_state, run_state.config.field.kind)
    engine = run_state.query_engine()
    view = query_view(field, engine, frame.camera)
    relevancy = engine.relevancy(view.decoded, args.prompt).numpy()
    mask = segment(relevancy, Protocol.for_width(frame.camera.width, run_state.config.query))
    mask_picture = np.where(mask[..., None], np.array([1.0, 0.85, 0.1]), 0.35 * view.rgb)
    slug = re.sub(r"[^a-z0-9]+", "-", args.prompt.lower()).strip("-")[:60]
    out = Path(args.out) if args.out else run_state.paths.pictures / f"query-{args.view}-{slug}.png"
    write_png(out, side_by_side(view.rgb, overlay(view.rgb, relevancy), mask_picture))
    print(f"query: '{args.prompt}' on test view {args.view} ({frame.name}); relevancy "
          f"{relevancy.min():.3f}..{relevancy.max():.3f}; wrote {out}")
