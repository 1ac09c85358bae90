"""Answer a text prompt on one test view: writes a relevancy picture.

Renders test view K with the trained field, walks every pixel's geodesic to the origin, decodes each
step, scores it against the prompt and aggregates (softmax by default). The PNG shows the render, the
relevancy heat map over it (min-max scaled) and the predicted mask of the evaluation protocol.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.verbs.common import field_help

    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("prompt", metavar="PROMPT", help='text prompt, e.g. "legs of the red chair"')
    parser.add_argument("--view", type=int, default=0, help="index of the test view (default 0)")
    parser.add_argument("--field", help=field_help("field to query"))
    parser.add_argument("--out", default=None, help="output PNG (default RUN/pictures/query-KIND-VIEW-PROMPT.png)")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.errors import InputError
    from openhype.verbs.common import chosen_kind, open_run, test_frame

    if not args.prompt.strip():
        raise InputError("PROMPT is empty")
    store, config = open_run(args)
    kind = chosen_kind(args, config)
    import numpy as np

    from openhype.pictures import overlay, picture_slug, side_by_side, write_png
    from openhype.protocol import Protocol, segment
    from openhype.query import engine_for, query_view, renders_language

    frame = test_frame(store, args.view)
    engine = engine_for(store, config.query)
    field = store.load_field(kind, engine.device)
    view = query_view(field, engine, frame.camera, renders_language(store, kind))
    relevancy = engine.relevancy(view.decoded, args.prompt).cpu().numpy()
    mask = segment(relevancy, Protocol.for_width(frame.camera.width, config.query))
    mask_picture = np.where(mask[..., None], np.array([1.0, 0.85, 0.1]), 0.35 * view.rgb)
    default = f"query-{kind}-{args.view}-{picture_slug(args.prompt)}.png"
    out = Path(args.out) if args.out else store.picture_file(default)
    write_png(out, side_by_side(view.rgb, overlay(view.rgb, relevancy), mask_picture))
    print(f"query: '{args.prompt}' on test view {args.view} ({frame.name}); relevancy "
          f"{relevancy.min():.3f}..{relevancy.max():.3f}; wrote {out}")
