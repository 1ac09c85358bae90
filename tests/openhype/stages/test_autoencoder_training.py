"""Training the hyperbolic auto-encoder (the stage's loop) on random trees."""

import pytest
import torch

from benchmarks.probes.trees import random_tree_hierarchies
from hyperbolic import lorentz, losses
from openhype.core.config import AutoencoderConfig
from openhype.core.errors import InputError
from openhype.stages.autoencoder_training import ImageHierarchy, collate, train_autoencoder


def test_bad_hierarchies_are_input_errors():
    with pytest.raises(InputError, match="empty"):
        train_autoencoder([], AutoencoderConfig(epochs=1))
    with pytest.raises(InputError, match="NaN"):
        ImageHierarchy(torch.full((2, 4), float("nan")), torch.tensor([-1, 0]))
    with pytest.raises(InputError, match="match"):
        ImageHierarchy(torch.zeros(3, 4), torch.tensor([-1, 0]))


def test_training_is_reproducible_from_the_seed():
    hierarchies = random_tree_hierarchies(3, dim=16, depth=3, seed=1)
    config = AutoencoderConfig(epochs=3, hidden_dims=(32,), latent_dim=8, images_per_batch=2, seed=5)
    first = train_autoencoder(hierarchies, config, progress=False)
    second = train_autoencoder(hierarchies, config, progress=False)
    assert first.epoch_losses == second.epoch_losses
    for a, b in zip(first.model.state_dict().values(), second.model.state_dict().values()):
        assert torch.equal(a, b)


@pytest.mark.slow
def test_learns_the_hierarchy_of_random_trees():
    hierarchies = random_tree_hierarchies(12, dim=64, depth=4, seed=0)
    result = train_autoencoder(hierarchies, AutoencoderConfig(epochs=200, seed=0), progress=False)
    features, parents, images = collate(hierarchies)
    with torch.no_grad():
        latents = result.model.encode(features)
    radius = lorentz.dist0(latents)
    has_parent = parents >= 0
    parent_nearer = (radius[parents[has_parent]] < radius[has_parent]).float().mean()
    children, candidates = losses.contrast_candidates(parents, images)
    distances = lorentz.pairwise_dist(latents[children], latents).masked_fill(~candidates, float("inf"))
    parent_first = (distances.argmin(dim=1) == parents[children]).float().mean()
    assert parent_nearer >= 0.95, parent_nearer
    assert parent_first >= 0.90, parent_first
    assert result.epoch_losses[result.best_epoch] == min(result.epoch_losses)


@pytest.mark.parametrize("loss, terms", [("distance_angle", ("distance", "angle")), ("distance", ("distance",)),
                                         ("angle", ("angle",))])
def test_the_loss_setting_chooses_the_contrastive_terms(loss, terms):
    from hyperbolic.autoencoder import AutoencoderSpec, HyperbolicAutoencoder
    from openhype.stages.autoencoder_training import autoencoder_loss

    hierarchies = random_tree_hierarchies(2, dim=16, depth=3, seed=2)
    torch.manual_seed(0)
    model = HyperbolicAutoencoder(AutoencoderSpec(input_dim=16, hidden_dims=(16,), latent_dim=4, curvature=1.0))
    values = autoencoder_loss(model, *collate(hierarchies), temperature=0.2, loss=loss)
    expected = values["reconstruction"] + sum(values[name] for name in terms)
    assert torch.allclose(values["total"], expected)


def test_the_default_loss_leaves_the_autoencoder_key_as_it_was():
    from openhype.core.config_loader import to_dict
    from openhype.stages.autoencoder_training import autoencoder_settings

    default = AutoencoderConfig()
    assert autoencoder_settings(default) == {k: v for k, v in to_dict(default).items() if k != "loss"}
    assert autoencoder_settings(AutoencoderConfig(loss="angle"))["loss"] == "angle"
