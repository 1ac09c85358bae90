"""Train the hyperbolic auto-encoder on a run's mask data.

Reads RUN/preprocess (from `openhype preprocess`), trains with the contrastive distance and angle
losses plus reconstruction (authors' optimiser and schedule; `autoencoder.*` in the config), and writes
RUN/autoencoder/autoencoder.pt (architecture, curvature, weights) and RUN/autoencoder/latents.npz:
every train mask's latent and its extrapolated target (pushed along its geodesic to the boundary).
An auto-encoder already trained on the same masks with the same settings is reused (--force retrains).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN", help="run directory (after `openhype preprocess`)")
    parser.add_argument("--epochs", type=int, help="training epochs (default: config autoencoder.epochs)")
    parser.add_argument("--force", action="store_true", help="train again even when a valid one exists")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> None:
    from openhype.verbs.common import open_run

    store, config = open_run(args, [f"autoencoder.epochs={args.epochs}"] if args.epochs is not None else [])
    from openhype.stages.autoencoder_training import train_run_autoencoder

    with store.lock("train-ae"):
        summary = train_run_autoencoder(store, config, progress=not args.quiet, force=args.force)
        store.save_config(config)
    state = "reused the trained auto-encoder in" if summary["reused"] else "wrote"
    tracks = f"; trained also on {summary['tracks']} tracks' mean features ({summary['tracked_share']:.0%} of the " \
        "masks in a track)" if "tracks" in summary else ""
    print(f"train-ae: {summary['images']} images, {summary['masks']} masks, best loss "
          f"{summary['best_loss']:.3f} at epoch {summary['best_epoch'] + 1}; "
          f"{summary['seconds_per_epoch']:.2f} s/epoch{tracks}; {state} {store.autoencoder_dir}")
