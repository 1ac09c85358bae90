"""Where a point trained on several views' disagreeing targets ends up: a loss that averages lands closer
to the true direction than any single view's target (what `benchmarks/bench_field_loss.py` measures for
every loss, the paper's geodesic loss included)."""

import functools

import pytest
import torch

from benchmarks.probes.consensus import angle_between, consensus, noisy_boundary_targets
from hyperbolic import losses

SEED, VIEWS, ANGLE = 0, 12, 0.3


@pytest.fixture(scope="module")
def targets():
    generator = torch.Generator().manual_seed(SEED)
    truth = torch.randn(32, dtype=torch.float64, generator=generator)
    return truth, noisy_boundary_targets(truth, VIEWS, ANGLE, generator)


def test_the_targets_scatter_by_the_asked_angle(targets):
    truth, points = targets
    assert float(angle_between(points, truth.expand_as(points)).mean()) == pytest.approx(ANGLE, rel=0.15)


@pytest.mark.parametrize("loss", [losses.angle_norm_loss, losses.tangent_mse_loss,
                                  functools.partial(losses.geodesic_at_radius_loss, radius=1.0)])
def test_an_averaging_loss_lands_closer_to_the_truth_than_any_single_target(targets, loss):
    truth, points = targets
    found = consensus(loss, points)
    to_truth = float(angle_between(found, truth))
    nearest_target = float(angle_between(points, found.expand_as(points)).min())
    assert to_truth < nearest_target
    assert to_truth < float(angle_between(points, truth.expand_as(points)).min())
