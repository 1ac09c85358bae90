"""What a trained field answers where the ground truth shows only the room: the background's features and walks.

The background of a test view is its pixels whose smallest ground-truth mask is the view's root (the room,
`MaskTree.view_roots`). For each run, over its first `--views` test views, this prints the median norm of the
field's rendered features there (beside the objects' pixels'), how much their directions agree (the mean
cosine of the unit features to their mean direction: 1 when the background shares one direction), and the share
of background pixels whose walk answers some scene prompt above 0.5 (the pixel path: every pixel's rendered
feature walked and decoded), and the same for the Gaussians the background shows most (the Gaussian path, the
eval's default: each Gaussian's lifted feature walked). The walk samples fixed radii along a feature's direction
whatever its norm (`hyperbolic.lorentz.geodesic_to_origin`), so a feature near the origin walks to the boundary
along whatever direction its noise has.

Usage: python -m benchmarks.bench_background RUN [RUN ...] [--views 4]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from openhype.core.config_loader import config_from_dict
from openhype.core.errors import run_script
from openhype.core.run_store import RunStore
from openhype.outputs.evaluation3d import scene_prompts
from openhype.query.engine import engine_for
from openhype.query.gaussians import decode_gaussians, gaussian_relevancies

BAR = 0.5  # a relevancy above the protocol's threshold: the pixel is drawn into that prompt's mask


def direction_agreement(features: torch.Tensor) -> float:
    """(P, D) -> the mean cosine of the unit features to their mean direction (1: one direction; ~0: scattered)."""
    unit = torch.nn.functional.normalize(features, dim=-1)
    mean = unit.mean(0)
    return float((unit @ mean).mean() / mean.norm().clamp_min(1e-12))


def background(run: str, views: int) -> str:
    store = RunStore(run).require()
    config = config_from_dict(store.saved_config())
    prompts = [label for label, _, _ in scene_prompts(store.scene())]
    engine, field, scene = engine_for(store, config.query), store.load_field("splat"), store.scene()
    records = {record.name: record for record in store.mask_data(splits=("test",)).test}
    norms, object_norms, agreement, answered, gaussians = [], [], [], [], set()
    for frame in scene.split("test")[:views]:
        record = records[frame.name]
        smallest = record.smallest_covering()
        room = (smallest >= 0) & record.tree.view_roots()[np.clip(smallest, 0, None)]
        with torch.no_grad():
            feature = field.render(frame.camera).feature
        norm = feature.norm(dim=-1).numpy()
        norms.append(norm[room])
        object_norms.append(norm[(smallest >= 0) & ~room])
        agreement.append(direction_agreement(feature[torch.from_numpy(room)]))
        relevancy = engine.relevancies(engine.view(feature), prompts).numpy()  # (P, H, W)
        answered.append(relevancy[:, room])
        # the Gaussians that composite most into the background (their largest weight there above 0.5)
        weights = torch.zeros(*room.shape, 1)
        weights[torch.from_numpy(room)] = 1.0
        share = field.splat_back(frame.camera, weights)[:, 0] / field.splat_back(
            frame.camera, torch.ones(*room.shape, 1))[:, 0].clamp_min(1e-12)
        gaussians.update(torch.nonzero(share > 0.5)[:, 0].tolist())
    lifted = field.lifted_features()[0][sorted(gaussians)]
    scores = gaussian_relevancies(engine, decode_gaussians(engine, lifted), prompts)  # (P, G)
    return (f"{run}: background feature norm median {np.median(np.concatenate(norms)):.2f} (objects "
            f"{np.median(np.concatenate(object_norms)):.2f}); directions' agreement {np.mean(agreement):.2f}; "
            f"pixels: {answers(np.concatenate(answered, axis=1), prompts)}; its {len(gaussians):,} Gaussians (the "
            f"Gaussian path): lifted norm median {float(lifted.norm(dim=-1).median()):.2f}, "
            f"{answers(scores.cpu().numpy(), prompts)}")


def answers(relevancy: np.ndarray, prompts: list[str]) -> str:
    """(P, X) relevancies of X pixels or Gaussians -> the share answering some prompt above `BAR`, how many
    prompts they answer, and the three they answer most (each's share of all X): one prompt for a background
    that shares one direction, many for one whose directions are noise."""
    above = relevancy > BAR
    share = above.mean(1)
    top = np.argsort(-share)[:3]
    return (f"{above.any(0).mean():.2f} answer a prompt > {BAR}, {int((share > 0.01).sum())} prompts each answered "
            f"by over 1% (" + ", ".join(f"{prompts[i]} {share[i]:.2f}" for i in top) + ")")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--views", type=int, default=4)
    args = parser.parse_args(argv)
    for run in args.runs:
        print(background(run, args.views), flush=True)


if __name__ == "__main__":
    run_script(main)
