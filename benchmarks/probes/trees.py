"""Random per-image hierarchies (no scene needed): synthetic inputs of the auto-encoder for its tests
and benchmarks.

Each image is a random tree (depth `depth`, branching 2-4); a node's feature is a noisy mixture of the
random unit vectors on its root-to-node path, so children resemble their ancestors.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from openhype.stages.autoencoder_training import ImageHierarchy


def random_tree_hierarchies(images: int, *, dim: int = 64, depth: int = 4, branching: tuple[int, int] = (2, 4),
                            noise: float = 0.05, max_nodes: int | None = None,
                            seed: int = 0) -> list[ImageHierarchy]:
    generator = torch.Generator().manual_seed(seed)
    hierarchies = []
    for _ in range(images):
        features, parents = [], []
        frontier = [(-1, [])]
        for _level in range(depth):
            next_frontier = []
            for parent, path in frontier:
                low, high = branching if parent >= 0 else (1, 1)
                for _child in range(int(torch.randint(low, high + 1, (1,), generator=generator))):
                    if max_nodes is not None and len(features) >= max_nodes:
                        break
                    direction = F.normalize(torch.randn(dim, generator=generator), dim=0)
                    node_path = path + [direction]
                    weights = torch.linspace(0.5, 1.0, len(node_path))
                    mixture = (weights[:, None] * torch.stack(node_path)).sum(0)
                    mixture = mixture + noise * torch.randn(dim, generator=generator)
                    features.append(F.normalize(mixture, dim=0))
                    parents.append(parent)
                    next_frontier.append((len(features) - 1, node_path))
            frontier = next_frontier
        hierarchies.append(ImageHierarchy(torch.stack(features), torch.tensor(parents)))
    return hierarchies
