"""Training the hyperbolic auto-encoder (the stage's loop) on random trees."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from benchmarks.common import AVX2_KERNELS
from benchmarks.probes.trees import random_tree_hierarchies
from hyperbolic import lorentz, losses
from openhype.core.config import AutoencoderConfig, Config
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


def test_the_settings_added_later_leave_the_autoencoder_key_as_it_was_at_their_defaults():
    from openhype.core.config_loader import to_dict
    from openhype.stages.autoencoder_training import autoencoder_settings

    def settings(**values):
        return autoencoder_settings(Config(autoencoder=AutoencoderConfig(**values)))

    default = AutoencoderConfig()
    assert settings() == {k: v for k, v in to_dict(default).items()
                          if k not in ("loss", "boundary_weight", "boundary_masks", "denoised_rank", "track_copies")}
    assert settings(loss="angle")["loss"] == "angle"
    assert settings(boundary_weight=1.0)["boundary_weight"] == 1.0
    assert settings(denoised_rank=32)["denoised_rank"] == 32
    assert settings()["precision"] == "float64"  # the new default trains anew
    assert "precision" not in settings(precision="float32")
    assert settings(boundary_masks="all")["boundary_masks"] == "all"
    tracked = settings(track_copies=True)  # keyed by what the tracks are matched by too
    assert tracked["track_copies"] is True and tracked["matching"]["consensus_overlap"] == 0.5


def test_a_track_copy_gives_each_mask_its_tracks_mean_feature():
    from openhype.stages.autoencoder_training import track_copies

    generator = torch.Generator().manual_seed(0)
    hierarchies = [ImageHierarchy(torch.randn(3, 8, generator=generator), torch.tensor([-1, 0, 0]))
                   for _ in range(2)]
    labels = np.array([0, 1, 2, 0, 1, 5])  # masks 0 and 3 one region, 1 and 4 another; 2 and 5 alone
    copies = track_copies(hierarchies, labels)
    unit = torch.nn.functional.normalize(torch.cat([h.features for h in hierarchies]), dim=-1)
    merged = torch.cat([c.features for c in copies])
    for first, second in ((0, 3), (1, 4)):
        expected = torch.nn.functional.normalize(unit[first] + unit[second], dim=0)
        assert torch.allclose(merged[first], expected, atol=1e-6)
        assert torch.allclose(merged[second], expected, atol=1e-6)
    assert torch.allclose(merged[[2, 5]], unit[[2, 5]], atol=1e-6)
    assert all(torch.equal(c.parent_index, h.parent_index) for c, h in zip(copies, hierarchies))


def test_the_boundary_term_is_the_reconstruction_of_the_leaves_extrapolated_targets():
    from hyperbolic.autoencoder import AutoencoderSpec, HyperbolicAutoencoder
    from openhype.stages.autoencoder_training import autoencoder_loss

    hierarchies = random_tree_hierarchies(2, dim=16, depth=3, seed=2)
    features, parents, images = collate(hierarchies)
    torch.manual_seed(0)
    model = HyperbolicAutoencoder(AutoencoderSpec(input_dim=16, hidden_dims=(16,), latent_dim=4, curvature=0.5))
    assert "boundary" not in autoencoder_loss(model, features, parents, images, temperature=0.2)
    values = autoencoder_loss(model, features, parents, images, temperature=0.2, boundary_weight=2.0)
    leaf = losses.leaves(parents)
    with torch.no_grad():
        targets = lorentz.to_boundary(model.encode_tangent(features[leaf]), c=0.5)
        expected = losses.reconstruction_loss(model.decode_tangent(targets), features[leaf])
    assert torch.allclose(values["boundary"], expected)
    assert torch.allclose(values["total"], values["reconstruction"] + values["distance"] + values["angle"]
                          + 2.0 * values["boundary"])
    values["total"].backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())


def test_training_with_the_boundary_term_decodes_the_leaves_targets_nearer_their_own_features():
    """The walk's first step: a leaf's extrapolated target decodes nearer its own feature (in error, and as
    the nearest of the leaves' features) with the term than without."""
    hierarchies = random_tree_hierarchies(6, dim=32, depth=3, seed=3)
    features, parents, _ = collate(hierarchies)
    leaf_features = torch.nn.functional.normalize(features[losses.leaves(parents)], dim=-1)
    error, own_nearest = {}, {}
    for weight in (0.0, 1.0):
        config = AutoencoderConfig(epochs=60, hidden_dims=(64,), latent_dim=8, images_per_batch=3, seed=0,
                                   boundary_weight=weight)
        model = train_autoencoder(hierarchies, config, progress=False).model
        with torch.no_grad():
            decoded = model.decode_tangent(lorentz.to_boundary(model.encode_tangent(leaf_features)))
        error[weight] = float(losses.reconstruction_loss(decoded, leaf_features))
        own = (decoded @ leaf_features.T).argmax(1) == torch.arange(len(leaf_features))
        own_nearest[weight] = float(own.float().mean())
    assert error[1.0] < error[0.0], error
    assert own_nearest[1.0] > own_nearest[0.0] + 0.15, own_nearest  # measured 0.19 -> 0.45


def test_denoised_copies_project_onto_the_leading_principal_directions():
    from openhype.stages.autoencoder_training import denoised_copies

    hierarchies = random_tree_hierarchies(3, dim=16, depth=3, seed=4)
    unit = torch.nn.functional.normalize(torch.cat([h.features for h in hierarchies]), dim=-1)
    full = denoised_copies(hierarchies, 16)  # the whole space: the features themselves
    assert torch.allclose(torch.cat([h.features for h in full]), unit, atol=1e-5)
    for copy, original in zip(full, hierarchies):
        assert torch.equal(copy.parent_index, original.parent_index)
    leading = torch.linalg.svd(unit.double(), full_matrices=False).Vh[0].float()
    one = torch.cat([h.features for h in denoised_copies(hierarchies, 1)])
    assert torch.allclose(one.abs() @ leading.abs(), torch.ones(len(one)), atol=1e-5)  # all on +-leading
    two = torch.cat([h.features for h in denoised_copies(hierarchies, 2)])
    assert torch.allclose(two.norm(dim=-1), torch.ones(len(two)), atol=1e-5)


def test_training_with_denoised_copies_differs_from_without_and_stays_finite():
    hierarchies = random_tree_hierarchies(4, dim=16, depth=3, seed=5)
    config = AutoencoderConfig(epochs=2, hidden_dims=(16,), latent_dim=4, images_per_batch=2, seed=0)
    plain = train_autoencoder(hierarchies, config, progress=False)
    denoised = train_autoencoder(hierarchies, dataclasses.replace(config, denoised_rank=4), progress=False)
    assert all(math.isfinite(loss) for loss in denoised.epoch_losses)
    assert denoised.epoch_losses != plain.epoch_losses


# the CPU's kernels, as a machine of another kind has them: AVX2 only, and no SIMD at all (the same on
# every x86 CPU, so the pair differs from the machine's own kernels wherever the test runs)
KERNELS = {"own": {}, "avx2": AVX2_KERNELS,
           "none": {"ATEN_CPU_CAPABILITY": "default", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
                    "ONEDNN_MAX_CPU_ISA": "SSE41"}}
# mean |difference| of the extrapolated targets (radius ~11) two kernels may leave: float64 training
# leaves at most 1.7e-4 on the tiny run, float32 1.7e-3 to 1.8e-2 (AMD EPYC with AVX-512)
KERNEL_TOLERANCE = 5e-4


def _targets_under(kernels: str, tiny_run, tmp_path, precision: str):
    """The tiny run's auto-encoder trained (300 epochs, 1 thread) by `openhype train-ae` in a subprocess
    with `kernels`; its masks' extrapolated targets (M, D)."""
    import os
    import shutil
    import subprocess
    import sys

    import numpy as np

    run = tmp_path / f"{precision}-{kernels}"
    shutil.copytree(tiny_run, run, ignore=shutil.ignore_patterns(".lock", "field", "cache", "eval"))
    env = {key: value for key, value in os.environ.items() if key not in AVX2_KERNELS}
    env.update({"OMP_NUM_THREADS": "1", **KERNELS[kernels]})
    subprocess.run([sys.executable, "-m", "openhype.cli", "train-ae", str(run), "--epochs", "300", "--quiet",
                    "--set", f"autoencoder.precision={precision}"], env=env, check=True, capture_output=True)
    return np.load(run / "autoencoder" / "latents.npz")["targets"].astype(np.float64)


@pytest.mark.slow
def test_the_trained_autoencoder_does_not_hang_on_the_cpu_kernels(tiny_run, tmp_path):
    import numpy as np

    targets = {kernels: _targets_under(kernels, tiny_run, tmp_path, "float64") for kernels in KERNELS}
    for first, second in [("own", "avx2"), ("own", "none"), ("avx2", "none")]:
        gap = np.abs(targets[first] - targets[second]).mean()
        assert gap <= KERNEL_TOLERANCE, (first, second, gap)
    # the control: in float32 the same training parts beyond the tolerance, so the case is sensitive
    own, none = (_targets_under(kernels, tiny_run, tmp_path, "float32") for kernels in ("own", "none"))
    assert np.abs(own - none).mean() > KERNEL_TOLERANCE
