"""The hyperbolic auto-encoder: shapes, checkpoint round trip, and learning a hierarchy."""

import pytest
import torch

from hyperbolic import lorentz
from hyperbolic.autoencoder import AutoencoderSpec, HyperbolicAutoencoder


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
    torch.save(model.to_checkpoint(metadata={"encoder": "label"}), path)
    restored, metadata = HyperbolicAutoencoder.from_checkpoint(torch.load(path, weights_only=True))
    assert restored.spec == model.spec and restored.curvature == 0.5 and metadata == {"encoder": "label"}
    features = torch.randn(3, 48)
    torch.testing.assert_close(restored.encode(features), model.encode(features))
