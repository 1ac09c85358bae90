"""Write the RGB render of one test view of a trained field (PNG)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("--view", type=int, default=0, help="index of the test view (default 0)")
    parser.add_argument("--field", help="field kind (default: config field.kind)")
    parser.add_argument("--out", default=None, help="output PNG (default RUN/pictures/render-VIEW.png)")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    import torch

    from openhype.pictures import write_png
    from openhype.pipeline import load_trained_field
    from openhype.verbs.common import open_run, test_frame

    run_state = open_run(args, [f"field.kind={args.field}"] if args.field else [])
    frame = test_frame(run_state, args.view)
    field = load_trained_field(run_state, run_state.config.field.kind)
    with torch.no_grad():
        rgb = field.render(frame.camera).rgb.clamp(0, 1).numpy()
    out = Path(args.out) if args.out else run_state.paths.pictures / f"render-{args.view}.png"
    write_png(out, rgb)
    print(f"render: test view {args.view} ({frame.name}) at {frame.camera.width}x{frame.camera.height}; wrote {out}")
