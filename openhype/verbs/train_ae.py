"""Train the hyperbolic auto-encoder on a run's mask data.

Reads RUN/preprocess (from `openhype preprocess`), trains with the contrastive distance and angle
losses plus reconstruction (authors' optimiser and schedule; `autoencoder.*` in the config), and writes
RUN/autoencoder/autoencoder.pt (architecture, curvature, weights) and RUN/autoencoder/latents.npz:
every train mask's latent and its extrapolated target (pushed along its geodesic to the boundary).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype preprocess`)")
    parser.add_argument("--epochs", type=int, help="training epochs (default: config autoencoder.epochs)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from openhype.pipeline import train_run_autoencoder
    from openhype.verbs.common import open_run, write_resolved_config

    run_state = open_run(args, [f"autoencoder.epochs={args.epochs}"] if args.epochs is not None else [])
    summary = train_run_autoencoder(run_state, progress=not args.quiet)
    write_resolved_config(run_state.paths, run_state.config)
    print(f"train-ae: {summary['images']} images, {summary['masks']} masks, best loss "
          f"{summary['best_loss']:.3f} at epoch {summary['best_epoch'] + 1}; "
          f"{summary['seconds_per_epoch']:.2f} s/epoch; wrote {run_state.paths.autoencoder}")
