"""benchmarks.probes.layouts: neighbour means across images, and the agreement of two neighbourhoods."""

import torch

from benchmarks.probes.layouts import _agreement, neighbour_means


def test_a_neighbour_mean_averages_the_most_similar_masks_of_other_images_only():
    unit = torch.eye(4, dtype=torch.float64)
    # masks 0 and 1 share an image and point almost the same way; 2 (other image) is 0's nearest elsewhere
    features = torch.stack([unit[0], unit[0] + 0.1 * unit[1], unit[0] + 0.5 * unit[2], unit[3]])
    means = neighbour_means(features, torch.tensor([0, 0, 1, 2]), neighbours=1)
    units = torch.nn.functional.normalize(features, dim=-1)
    torch.testing.assert_close(means[0], torch.nn.functional.normalize(units[0] + units[2], dim=0))
    assert means.norm(dim=-1).allclose(torch.ones(4, dtype=torch.float64))


def test_neighbourhoods_agree_fully_with_themselves_and_less_when_shuffled():
    generator = torch.Generator().manual_seed(0)
    means = torch.nn.functional.normalize(torch.randn(40, 8, generator=generator, dtype=torch.float64), dim=-1)
    assert _agreement(means, means) == 1.0
    assert _agreement(means, means[torch.randperm(40, generator=generator)]) < 0.5
