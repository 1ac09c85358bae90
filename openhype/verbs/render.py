"""Write the RGB render of one test view of a trained field (PNG)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.verbs.common import field_help

    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("--view", type=int, default=0, help="index of the test view (default 0)")
    parser.add_argument("--field", help=field_help("field to render"))
    parser.add_argument("--out", default=None, help="output PNG (default RUN/pictures/render-KIND-VIEW.png)")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.verbs.common import chosen_kind, open_run, test_frame

    store, config = open_run(args)
    with store.lock("render", shared=True):  # train's clean-up keeps away from what it writes
        kind = chosen_kind(args, config)
        import torch

        from openhype.core.atomic import check_writable
        from openhype.core.device import resolve_device
        from openhype.outputs.pictures import write_png

        frame = test_frame(store, args.view)
        out = Path(args.out) if args.out else store.picture_file(f"render-{kind}-{args.view}.png")
        check_writable(out)
        field = store.load_field(kind, resolve_device(config.query.device, "query.device"))
        with torch.no_grad():
            rgb = field.render(frame.camera).rgb.clamp(0, 1).cpu().numpy()
        write_png(out, rgb)
        print(f"render: test view {args.view} ({frame.name}) at {frame.camera.width}x{frame.camera.height}; "
              f"wrote {out}")
