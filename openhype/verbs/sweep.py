"""Sweep config settings over scenes and seeds: the paper's ablation tables (OUT/sweep.md, OUT/sweep.json).

Each (scene, seed, setting) is preprocessed, auto-encoded, trained and evaluated once, for each field of
--fields. --set-grid KEY=V1,V2,... sweeps a config key (repeatable: the grid is the product of them);
--preset names one of the paper's tables: latent-dim (autoencoder.latent_dim 3/16/32/64, the fields'
feature_dim following it), steps (query.steps 10/20/30), ae-loss (autoencoder.loss distance / angle /
distance_angle), aggregation (query.aggregation softmax/max/mean/sum), negatives (query.negatives
stepwise/aggregated/none), noisy-views (preprocess.noisy_view_fraction 0/0.33 x noisy_view_sigma
0.2/0.4); --set-grid adds keys to a preset. Settings with the same preprocessing and auto-encoder share
the run directory OUT/SCENE/seed-S (others get OUT/SCENE/KEY=VALUE/seed-S); each finished unit is
recorded there, so a killed sweep run again does only what is missing. --executor ray runs the run
directories side by side on Ray (a local Ray of --workers CPUs, or the cluster at --ray-address), one
torch thread per unit, as the local executor does. The sweep says how many units it plans before it builds
them, and refuses more than --max-units (default 1,000). Besides the tables: a plot per swept key
(OUT/sweep-KEY.png).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from openhype.studies.sweep.grid import (  # the config module only: `openhype --help` stays instant
        MAX_UNITS,
        PRESETS,
    )

    parser.add_argument("scenes", metavar="SCENE[,SCENE...]", help="scene folders (synthetic: prompt annotations)")
    parser.add_argument("out", metavar="OUT", help="output folder")
    parser.add_argument("--set-grid", metavar="KEY=V1,V2,...", action="append", default=[], dest="grid",
                        help="sweep a config key over these values (repeatable; the grid is the product)")
    parser.add_argument("--preset", metavar="NAME", help=f"one of the paper's ablation tables: {', '.join(PRESETS)}")
    parser.add_argument("--seeds", type=int, default=1,
                        help="seeds, each drawing the label noise, the auto-encoder and the field (default 1)")
    parser.add_argument("--fields", default="splat", help="comma-separated field kinds (default splat)")
    parser.add_argument("--executor", default="local", metavar="local|ray",
                        help="local: one unit after another in this process (default); ray: on Ray")
    parser.add_argument("--ray-address", metavar="ADDRESS",
                        help="a running Ray cluster (HOST:PORT, ray://HOST:PORT or auto; default: start a "
                             "local Ray)")
    parser.add_argument("--workers", type=int, help="CPUs of the local Ray (default: all)")
    parser.add_argument("--max-units", type=int, default=MAX_UNITS, metavar="N",
                        help=f"refuse a plan of more units than this (default {MAX_UNITS:,}; a unit is one "
                             f"setting, scene, seed and field)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar (the progress lines stay)")


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from openhype.core.config_loader import to_dict
    from openhype.studies.sweep.grid import sweep_grid
    from openhype.verbs.common import resolve_config

    config = resolve_config(args)
    out = Path(args.out)
    scenes = [Path(scene.strip()) for scene in args.scenes.split(",") if scene.strip()]
    fields = [kind.strip() for kind in args.fields.split(",") if kind.strip()]
    # a huge grid answers from its axes alone, a bad one before torch loads
    planned = sweep_grid(to_dict(config), args.preset, args.grid, len(scenes), args.seeds, len(fields),
                         args.max_units, announce=lambda units: print(f"sweep: plans {units:,} unit(s)", flush=True))
    from openhype.studies.sweep.runner import run_sweep

    table = run_sweep(scenes, out, config, args.preset, args.grid, fields, seeds=args.seeds,
                      executor=args.executor, ray_address=args.ray_address, workers=args.workers,
                      progress=not args.quiet, max_units=args.max_units, planned=planned)
    print((out / "sweep.md").read_text())
    print(f"sweep: {len(table['units'])} units over {len(table['settings'])} settings; wrote {out / 'sweep.md'}, "
          f"{out / 'sweep.json'} and {len(table['axes'])} plot(s)")
