"""The hyperbolic auto-encoder: shapes, checkpoint round trip, and learning a hierarchy."""

import torch

from hyperbolic import lorentz, losses
from hyperbolic.autoencoder import AutoencoderSpec, HyperbolicAutoencoder
from openhype.autoencoder_training import ImageHierarchy, collate, train_autoencoder
from openhype.config import AutoencoderConfig
from openhype.errors import InputError
from tests.synthetic_trees import random_tree_hierarchies

import pytest


def test_shapes_and_unit_norm_decode():
    model = HyperbolicAutoencoder(AutoencoderSpec(input_dim=384))
    latents, decoded = model(torch.randn(7, 384))
    assert latents.shape == (7, 32) and decoded.shape == (7, 384)
    torch.testing.assert_close(decoded.norm(dim=-1), torch.ones(7))
    assert (lorentz.dist0(latents) <= lorentz.BOUNDARY_RADIUS + 1e-4).all()
    with pytest.raises(ValueError, match="384"):
        model.encode(torch.randn(2, 512))


def test_default_architecture_follows_the_release():
    model = HyperbolicAutoencoder()
    sizes = [(m.in_features, m.out_features) for m in model.encoder if isinstance(m, torch.nn.Linear)]
    assert sizes == [(512, 512), (512, 256), (256, 128), (128, 64), (64, 32)]
    decoder_sizes = [(m.in_features, m.out_features) for m in model.decoder.modules() if isinstance(m, torch.nn.Linear)]
    assert decoder_sizes == [(32, 64), (64, 128), (128, 256), (256, 512), (512, 512)]
    assert not isinstance(list(model.encoder)[-1], torch.nn.GELU)


def test_checkpoint_restores_curvature_dimensions_and_weights(tmp_path):
    model = HyperbolicAutoencoder(AutoencoderSpec(input_dim=48, hidden_dims=(32, 16), latent_dim=8, curvature=0.5))
    path = tmp_path / "ae.pt"
    model.save(path, metadata={"encoder": "label"})
    restored, metadata = HyperbolicAutoencoder.load(path)
    assert restored.spec == model.spec and restored.curvature == 0.5 and metadata == {"encoder": "label"}
    features = torch.randn(3, 48)
    torch.testing.assert_close(restored.encode(features), model.encode(features))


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
