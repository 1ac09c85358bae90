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
    from pathlib import Path

    from openhype.autoencoder_training import ImageHierarchy, train_autoencoder
    from openhype.latents import compute_mask_latents, save_mask_latents
    from openhype.preprocess import load_mask_data
    from openhype.run_dir import RunPaths
    from openhype.verbs.common import resolve_config, write_resolved_config

    run_paths = RunPaths(Path(args.run_dir))
    flags = [f"autoencoder.epochs={args.epochs}"] if args.epochs is not None else []
    config = resolve_config(args, run_paths, extra_overrides=flags)
    mask_data = load_mask_data(run_paths, splits=("train",))
    hierarchies = [ImageHierarchy(record.features, record.parent) for record in mask_data.train if len(record)]
    result = train_autoencoder(hierarchies, config.autoencoder, progress=not args.quiet)
    result.model.save(run_paths.autoencoder_checkpoint, metadata={
        "encoder": mask_data.encoder_name, "best_epoch": result.best_epoch,
        "epoch_losses": result.epoch_losses, "seconds_per_epoch": result.seconds_per_epoch})
    latents = compute_mask_latents(result.model, [r.name for r in mask_data.train],
                                   [r.features for r in mask_data.train])
    save_mask_latents(run_paths.latents, latents)
    write_resolved_config(run_paths, config)
    print(f"train-ae: {len(hierarchies)} images, {len(latents.latents)} masks, best loss "
          f"{min(result.epoch_losses):.3f} at epoch {result.best_epoch + 1}; "
          f"{result.seconds_per_epoch:.2f} s/epoch; wrote {run_paths.autoencoder}")
