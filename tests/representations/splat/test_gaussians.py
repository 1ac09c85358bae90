"""Moving Gaussians by a similarity (`similarity_transformed`): positions, sizes and orientations (as the
rasteriser reads them), and the render from the moved camera equal to the render before the move,
view-dependent colour (the rotated SH bands) included."""

import math

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from representations.base import Camera
from representations.splat.config import SplatConfig
from representations.splat.field import SplatField
from representations.splat.gaussians import Gaussians, similarity_transformed
from representations.splat.projection import quaternion_to_rotation

TURN = Rotation.from_euler("xyz", [100.0, -20.0, 35.0], degrees=True)
SHIFT, SCALE = torch.tensor([0.3, -1.2, 0.5], dtype=torch.float64), 0.37


def blob(n=300, seed=0):
    g = torch.Generator().manual_seed(seed)
    return Gaussians(means=torch.randn(n, 3, generator=g) * 0.5, quats=torch.randn(n, 4, generator=g),
                     log_scales=torch.full((n, 3), math.log(0.06)) + 0.3 * torch.randn(n, 3, generator=g),
                     opacity_logits=torch.randn(n, generator=g), sh0=0.5 * torch.randn(n, 1, 3, generator=g),
                     shN=0.4 * torch.randn(n, 15, 3, generator=g), features=torch.zeros(n, 2))


def test_positions_sizes_and_orientations_follow_the_similarity():
    gaussians = blob()
    rotation = torch.from_numpy(TURN.as_matrix())
    moved = similarity_transformed(gaussians, rotation, SHIFT, SCALE)
    expected = SCALE * gaussians.means.double().numpy() @ TURN.as_matrix().T + SHIFT.numpy()
    np.testing.assert_allclose(moved.means.numpy(), expected, atol=1e-5)
    # orientations as the rasteriser reads them (its own quaternion -> matrix): turned by R
    before, after = quaternion_to_rotation(gaussians.quats.double()), quaternion_to_rotation(moved.quats.double())
    np.testing.assert_allclose(after.numpy(), (rotation @ before).numpy(), atol=1e-5)
    np.testing.assert_allclose(moved.log_scales.numpy(), gaussians.log_scales.numpy() + math.log(SCALE), atol=1e-6)


def test_the_moved_splat_renders_from_the_moved_camera_as_before():
    gaussians = blob()
    config = SplatConfig(feature_dim=2, densify=False)
    c2w = torch.eye(4)
    c2w[:3, :3] = torch.from_numpy(Rotation.from_euler("y", 25, degrees=True).as_matrix()).float()
    c2w[:3, 3] = torch.tensor([-1.0, 0.2, -2.5])
    camera = Camera(40.0, 40.0, 24.0, 18.0, 48, 36, c2w)
    move = torch.eye(4, dtype=torch.float64)
    move[:3, :3], move[:3, 3] = SCALE * torch.from_numpy(TURN.as_matrix()), SHIFT
    moved_c2w = (move @ c2w.double()).float()
    moved_c2w[:3, :3] /= SCALE  # the camera turns and moves with the scene; its axes stay unit
    moved_camera = Camera(40.0, 40.0, 24.0, 18.0, 48, 36, moved_c2w)
    before = SplatField(config, gaussians, 1.0).render(camera).rgb
    after = SplatField(config, similarity_transformed(gaussians, torch.from_numpy(TURN.as_matrix()), SHIFT, SCALE),
                       1.0).render(moved_camera).rgb
    assert before.std() > 0.05  # the view shows the splat
    assert (after - before).abs().max() < 2e-3
    # without rotating the SH bands the view-dependent colour would differ
    unrotated = similarity_transformed(gaussians, torch.from_numpy(TURN.as_matrix()), SHIFT, SCALE)
    unrotated.shN = gaussians.shN
    wrong = SplatField(config, unrotated, 1.0).render(moved_camera).rgb
    assert (wrong - before).abs().max() > 0.05
