"""Answer a text prompt: a relevancy picture of one test view, or the relevancy of every Gaussian.

Renders test view K with the trained field, walks every pixel's geodesic to the origin, decodes each
step, scores it against the prompt and aggregates (softmax by default). The PNG shows the render, the
relevancy heat map over it (min-max scaled) and the predicted mask of the evaluation protocol.

With a field that has Gaussians the view is answered on them by default (query.path=auto: their decoded
geodesics, cached in the run, scored and composited; query.path=pixels decodes every pixel instead).

--gaussians OUT.ply (fields with Gaussians) renders nothing: each Gaussian's feature (lifted by default,
query.gaussian_features) is walked and scored the same way, and OUT.ply is a 3DGS PLY that splat viewers
open, coloured by the relevancy (turbo), with a `relevancy` property; --select keeps only the Gaussians
above --threshold (the protocol's normalisation: min-max, x2 - 1, clipped; default query.threshold);
--step K scores one geodesic step (1 = finest, at the boundary) instead of the aggregate.

--pixel X,Y (column, row of test view K) lists that pixel's hierarchy instead: its geodesic is walked to
the origin and, for each step (1 = finest, at the boundary .. T = coarsest), the radius and the phrases
that score highest: PROMPT, the --phrases and, for a synthetic scene, every object and part label.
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
    parser.add_argument("--gaussians", metavar="OUT.ply", help="score the Gaussians themselves; write this PLY")
    parser.add_argument("--select", action="store_true", help="with --gaussians: keep only those above --threshold")
    parser.add_argument("--threshold", type=float, default=None,
                        help="with --select: normalised relevancy to keep (default: config query.threshold)")
    parser.add_argument("--step", type=int, default=None,
                        help="score geodesic step K (1 = finest) instead of the aggregate")
    parser.add_argument("--pixel", metavar="X,Y", help="list the hierarchy of pixel (column X, row Y) of the view")
    parser.add_argument("--phrases", metavar="TEXT", default="",
                        help='with --pixel: more phrases to score, comma-separated ("seat, backrest")')


def parse_pixel(text: str) -> tuple[int, int]:
    """"X,Y" -> (column, row)."""
    from openhype.core.errors import InputError

    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return int(parts[0]), int(parts[1])
    except ValueError:
        raise InputError(f"--pixel {text!r}: expected X,Y (column,row), e.g. --pixel 24,18") from None


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.core.errors import InputError
    from openhype.verbs.common import chosen_kind, open_run, test_frame

    if not args.prompt.strip():
        raise InputError("PROMPT is empty")
    if (args.select or args.threshold is not None) and not args.gaussians:
        raise InputError("--select and --threshold go with --gaussians")
    if args.threshold is not None and not 0.0 <= args.threshold <= 1.0:
        raise InputError(f"--threshold: {args.threshold} is not in 0..1")
    if args.phrases and args.pixel is None:
        raise InputError("--phrases goes with --pixel")
    if args.pixel is not None:
        pixel = parse_pixel(args.pixel)
        if args.gaussians or args.step is not None or args.out:
            raise InputError("--pixel lists every geodesic step of one pixel; it takes no --gaussians, --step or --out")
    if args.gaussians:
        from openhype.outputs.export import ply_path

        ply_path(args.gaussians)
    store, config = open_run(args)
    with store.lock("query", shared=True):  # train's clean-up keeps away from what it writes
        kind = chosen_kind(args, config)
        if args.gaussians:
            query_gaussians(args, store, config, kind)
            return
        if args.pixel is not None:
            query_pixel(args, store, config, kind, pixel)
            return
        frame = test_frame(store, args.view)
        import numpy as np

        from openhype.core.atomic import check_writable
        from openhype.outputs.pictures import overlay, picture_slug, side_by_side, write_png
        from openhype.outputs.protocol import Protocol, segment
        from openhype.query.engine import engine_for, query_view, renders_language
        from openhype.query.gaussians import check_step

        default = f"query-{kind}-{args.view}-{picture_slug(args.prompt)}.png"
        out = Path(args.out) if args.out else store.picture_file(default)
        check_writable(out)  # before the models load and the view is scored
        engine = engine_for(store, config.query)
        check_step(args.step, engine.config.steps)
        field = store.load_field(kind, engine.device)
        how = ""
        from openhype.query.composited import GaussianScorer, takes_gaussian_path
        from openhype.query.gaussians import cached_decoded_gaussians

        if takes_gaussian_path(config.query, field, f"the {kind} field", renders_language(store, kind)):
            import torch

            gaussians = cached_decoded_gaussians(store, kind, field, engine)
            composited = GaussianScorer(engine, field, gaussians).view(frame.camera)
            relevancy = composited.relevancy(args.prompt, args.step).cpu().numpy()
            with torch.no_grad():
                rgb = field.render(frame.camera).rgb.clamp(0, 1).cpu().numpy()
            made = "loaded from the cache" if gaussians.cached else "decoded"
            how = (f" (gaussian path: {gaussians.count} Gaussians {made} in {gaussians.seconds:.1f} s, scored and "
                   f"composited in {composited.seconds:.2f} s)")
        else:
            view = query_view(field, engine, frame.camera, renders_language(store, kind))
            rgb = view.rgb
            if args.step is None:
                relevancy = engine.relevancy(view.decoded, args.prompt).cpu().numpy()
            else:
                relevancy = engine.step_relevancy(view.decoded, args.prompt)[..., args.step - 1].cpu().numpy()
        mask = segment(relevancy, Protocol.for_width(frame.camera.width, config.query))
        mask_picture = np.where(mask[..., None], np.array([1.0, 0.85, 0.1]), 0.35 * rgb)
        write_png(out, side_by_side(rgb, overlay(rgb, relevancy), mask_picture))
        print(f"query: '{args.prompt}' on test view {args.view} ({frame.name}){how}; relevancy "
              f"{relevancy.min():.3f}..{relevancy.max():.3f}; wrote {out}")


def query_gaussians(args: argparse.Namespace, store, config, kind: str) -> None:
    import time

    from openhype.outputs.export import write_relevancy_ply
    from openhype.query.engine import engine_for
    from openhype.query.gaussians import cached_decoded_gaussians, check_step, gaussian_relevancies, selected
    from openhype.stages.lifting import gaussian_features

    check_step(args.step, config.query.steps)  # what the arguments alone decide, before the decode
    engine = engine_for(store, config.query)
    field = store.load_field(kind, engine.device)
    features = gaussian_features(field, config.query.gaussian_features, f"--gaussians: {store.field_dir(kind)}")
    splat = field.to_gaussians(features)
    started = time.perf_counter()
    gaussians = cached_decoded_gaussians(store, kind, field, engine)  # the features above, decoded once per run
    relevancy = gaussian_relevancies(engine, gaussians, [args.prompt], args.step)[0].cpu()
    seconds = time.perf_counter() - started
    threshold = config.query.threshold if args.threshold is None else args.threshold
    keep = selected(relevancy, threshold) if args.select else relevancy == relevancy  # all of them
    what = (f"geodesic step {args.step} of {config.query.steps} (1 = finest)" if args.step
            else f"{config.query.aggregation} aggregate over {config.query.steps} geodesic steps")
    written = write_relevancy_ply(args.gaussians, store, splat, relevancy, keep, args.prompt, what)
    print(f"query: '{args.prompt}' on {gaussians.count} Gaussians ({config.query.gaussian_features} features; "
          f"{what}) in {seconds:.2f} s ({'loading' if gaussians.cached else 'decoding'} "
          f"{gaussians.seconds:.2f} s); relevancy {float(relevancy.min()):.3f}..{float(relevancy.max()):.3f}; "
          f"wrote {written} Gaussians to {args.gaussians}")


def query_pixel(args: argparse.Namespace, store, config, kind: str, pixel: tuple[int, int]) -> None:
    import torch

    from openhype.core.errors import InputError
    from openhype.outputs.walks import chain, lines, scene_phrases, split_phrases, walk
    from openhype.query.engine import engine_for, renders_language
    from openhype.verbs.common import test_frame

    frame = test_frame(store, args.view)
    camera, (column, row) = frame.camera, pixel
    if not (0 <= column < camera.width and 0 <= row < camera.height):
        raise InputError(f"--pixel {column},{row}: test view {args.view} is {camera.width}x{camera.height} "
                         f"(columns 0..{camera.width - 1}, rows 0..{camera.height - 1})")
    if renders_language(store, kind):
        raise InputError(f"--pixel: the {kind} field renders encoder features; it has no geodesic to walk")
    engine = engine_for(store, config.query)
    field = store.load_field(kind, engine.device)
    scene = store.scene()
    phrases = scene_phrases(scene, [args.prompt, *split_phrases(args.phrases)])
    with torch.no_grad():
        tangent = field.render(camera, pixels=torch.tensor([row * camera.width + column])).feature[0]
    steps = walk(engine, tangent, phrases)
    print(f"query: hierarchy of pixel ({column}, {row}) of test view {args.view} ({frame.name}) over "
          f"{len(phrases)} phrases; step 1 = finest (boundary) .. {len(steps)} = coarsest (origin)")
    for line in lines(steps):
        print(f"  {line}")
    print(f"  fine -> coarse: {chain(steps)}")
    if scene.synthetic is not None:
        objects, parts = scene.synthetic.load_ids(frame)
        truth = [scene.synthetic.part(int(parts[row, column])).label] if parts[row, column] else []
        truth += [scene.synthetic.object(int(objects[row, column])).label] if objects[row, column] else []
        print(f"  ground truth: {' -> '.join(truth) if truth else 'the room (no object)'}")
