"""Train a scene field (splat or NeRF) on RGB and the extrapolated hyperbolic targets.

One loop for every field: RGB loss plus the field feature loss (geodesic distance between the exp-mapped
rendered tangent and its target, plus the squared gap of their norms). Checkpoints go to
RUN/field/KIND/checkpoint.pt every `train.checkpoint_every` steps; run the same command again after an
interruption and training continues from the last checkpoint. Ablations: --set train.target=latent (no
extrapolation), --set train.feature_loss=tangent_mse.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype train-ae`)")
    parser.add_argument("--field", help="field kind: splat | nerf (default: config field.kind)")
    parser.add_argument("--steps", type=int, help="training steps (default: config train.steps)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from openhype.pipeline import train_run_field
    from openhype.verbs.common import open_run, write_resolved_config

    flags = [f"field.kind={args.field}"] if args.field else []
    flags += [f"train.steps={args.steps}"] if args.steps is not None else []
    run_state = open_run(args, flags)
    summary = train_run_field(run_state, run_state.config.field.kind, progress=not args.quiet)
    write_resolved_config(run_state.paths, run_state.config)
    print(f"train: {summary['kind']} field, {summary['steps']} steps in {summary['train_s']:.1f} s; "
          f"wrote {run_state.paths.field(summary['kind'])}")
