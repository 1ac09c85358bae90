"""Explore a trained run in the browser: the scene, a text query at any granularity, a pixel's hierarchy.

Starts a viser server and prints its URL. A splat field's Gaussians are drawn by the browser itself (no
GPU needed on the server) and coloured by their relevancy to the Prompt; a NeRF field is rendered on the
server for the browser's camera. The train (grey) and test (orange) cameras are drawn as frustums.

GUI: Prompt (text query), Granularity (geodesic step: 1 = finest, at the boundary .. T = coarsest, near
the origin), Aggregate (the softmax aggregate over every step instead), Show (RGB | relevancy | both),
Phrases (more phrases for the hierarchy), Cameras (the frustums on or off). The relevancy map of the
current view is computed in the background; clicking a point lists its hierarchy from fine to coarse (the
scene's labels for a synthetic scene, plus the Prompt and the Phrases). Ctrl-C stops the server.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.verbs.common import field_help

    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train`)")
    parser.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080; 0: any free port)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1; 0.0.0.0 for other machines)")
    parser.add_argument("--field", help=field_help("field to view"))
    parser.add_argument("--prompt", default="", help="the Prompt to start with")
    parser.add_argument("--max-splats", type=int, default=None,
                        help="Gaussians sent to the browser at most, the most visible (opacity x size; default "
                             "1,000,000); all of them are scored")
    parser.add_argument("--map-width", type=int, default=128,
                        help="width in pixels of the current view's relevancy map (default 128)")


def run(args: argparse.Namespace) -> None:
    import signal
    import threading

    from openhype.core.errors import InputError
    from openhype.verbs.common import chosen_kind, open_run

    if not 16 <= args.map_width <= 1024:
        raise InputError(f"--map-width {args.map_width}: choose 16..1024 pixels")
    if args.max_splats is not None and args.max_splats < 1:
        raise InputError(f"--max-splats {args.max_splats}: send at least one Gaussian")
    store, config = open_run(args)
    kind = chosen_kind(args, config)
    from openhype.outputs.viewer.app import load_viewer

    with store.lock("view", shared=True):  # while it decodes into RUN/cache; not while it serves
        viewer = load_viewer(store, config, kind, host=args.host, port=args.port, prompt=args.prompt,
                             map_width=args.map_width, log=lambda line: print(line, flush=True),
                             **({} if args.max_splats is None else {"max_splats": args.max_splats}))
    stopped = threading.Event()
    # Ctrl-C and SIGTERM both set the event: a process started with SIGINT ignored (inherited from its
    # parent, e.g. a test runner after Ray) gets no KeyboardInterrupt, so SIGINT is handled explicitly.
    previous = {sig: signal.signal(sig, lambda *_: stopped.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(f"view: {kind} field of {store.root} at {viewer.url} (Ctrl-C stops)", flush=True)
    try:
        while not stopped.wait(0.5):
            pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        viewer.stop()
    print("view: stopped", flush=True)
