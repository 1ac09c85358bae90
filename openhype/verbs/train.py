"""Train a scene field (splat, NeRF or any registered kind) on RGB and the extrapolated hyperbolic targets.

One loop for every field: RGB loss plus the field feature loss (by default the squared distance between
the rendered tangent vector and its target; --set train.feature_loss=geodesic is the paper's geodesic
distance between the exp-mapped points plus the squared gap of their norms). Checkpoints go to
RUN/field/KIND/checkpoint.pt every `train.checkpoint_every` steps; run the same command again after an
interruption and training continues from the last checkpoint. A finished field of the same settings is
reused; replacing one trained under other settings (or more steps) needs --force. After a third of the
steps (train.consensus_at) the field's depth matches every train mask to the masks of the other views that
show the same region, and each target becomes the target of the mean encoder feature of the mask and its
matches (--set train.consensus_space=targets averages the targets' directions instead; --set
train.consensus=none keeps every view's own target, as the paper). Ablations: --set train.target=latent
(no extrapolation), --set train.feature_loss=geodesic|angle_norm|geodesic_at_radius. --set train.rgb_only=true
trains colour and geometry only, then matches the masks through the trained depth and lifts the targets.

--from FILE brings in a splat trained elsewhere instead of training one (a 3DGS PLY of INRIA, gsplat or
nerfstudio, SuperSplat's compressed PLY, or antimatter15's .splat): its Gaussians are kept as they are, checked
against the train images (PSNR printed; a splat in another frame is refused), and given the hierarchy by the
consensus and the lift. A nerfstudio splat needs --transforms, its run's dataparser_transforms.json.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.verbs.common import field_help

    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train-ae`)")
    parser.add_argument("--field", help=field_help("field kind to train"))
    parser.add_argument("--steps", type=int, help="training steps (default: config train.steps)")
    parser.add_argument("--force", action="store_true",
                        help="replace a finished field trained under other settings or more steps")
    parser.add_argument("--from", dest="splat_file", metavar="FILE",
                        help="bring in this trained splat (.ply, compressed .ply, .splat) instead of training one")
    parser.add_argument("--transforms", metavar="JSON",
                        help="with --from: nerfstudio's dataparser_transforms.json of the run that trained it")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from openhype.core.errors import InputError
    from openhype.verbs.common import open_run

    if args.splat_file is None and args.transforms is not None:
        raise InputError("--transforms: only with --from FILE (it places an imported splat)")
    if args.splat_file is not None and (args.steps is not None or args.field not in (None, "splat")):
        raise InputError("--from: an imported splat is a splat field and is not trained (no --steps, no --field)")
    flags = [f"field.kind={args.field}"] if args.field else []
    flags += ["field.kind=splat"] if args.splat_file is not None else []  # later verbs read the imported splat
    flags += [f"train.steps={args.steps}"] if args.steps is not None else []
    store, config = open_run(args, flags)  # checked before the stage (and torch) is imported
    if args.splat_file is not None:
        import_splat(store, config, args)
        return
    from openhype.stages.training import train_run_field

    with store.lock("train"):
        summary = train_run_field(store, config, config.field.kind, progress=not args.quiet, force=args.force)
        store.save_config(config)
    state = "reused the finished field in" if summary["reused"] else "wrote"
    print(f"train: {summary['kind']} field, {summary['steps']} steps in {summary['train_s']:.1f} s; "
          f"{state} {store.field_dir(summary['kind'])}")


def import_splat(store, config, args: argparse.Namespace) -> None:
    """`train --from FILE`: the splat of FILE made the run's splat field (`openhype.stages.splat_import`)."""
    from pathlib import Path

    from openhype.stages.splat_import import import_run_splat

    transforms = None if args.transforms is None else Path(args.transforms)
    with store.lock("train"):
        summary = import_run_splat(store, config, Path(args.splat_file), transforms, progress=not args.quiet,
                                   force=args.force)
        store.save_config(config)
    state = "kept the splat already imported from it in" if summary["reused"] else "wrote"
    imported = summary["imported"]
    print(f"train: imported {imported['gaussians']:,} Gaussians ({imported['format']}, PSNR {imported['psnr']:.1f} dB "
          f"on the train views), lifted in {summary['train_s']:.1f} s; {state} {store.field_dir('splat')}")
