"""The NeRF's export: surface points back-projected from the expected depth, with their features."""

import numpy as np
import torch

from representations.base import Camera, RenderOutput
from representations.nerf.export import surface_points


class PlaneField:
    """A stand-in field: an opaque plane z = 2 in front of the camera on the left half of the image only;
    its feature at a point is the point itself."""

    feature_dim = 3
    device = torch.device("cpu")

    def render(self, camera, pixels):
        origins, _ = camera.rays(pixels)
        depth = 2.0 - origins[:, 2]  # camera z of the plane (the camera looks along +z)
        columns = pixels % camera.width
        opacity = torch.where(columns < camera.width // 2, 0.8, 0.1)
        return RenderOutput(rgb=opacity[:, None] * torch.tensor([0.5, 0.25, 1.0]), feature=torch.zeros(len(pixels), 3),
                            depth=depth, opacity=opacity)

    def feature_at(self, positions):
        return positions.clone()


def test_surface_points_back_project_the_expected_depth():
    camera = Camera(20.0, 20.0, 8.0, 6.0, 16, 12, torch.eye(4))
    positions, colours, features = surface_points(PlaneField(), [camera, camera], max_points=50, seed=1)
    assert 0 < len(positions) <= 50
    np.testing.assert_allclose(positions[:, 2].numpy(), 2.0, atol=1e-5)
    assert (positions[:, 0] < 0).all()  # only the opaque left half (x < 0 in OpenCV)
    np.testing.assert_allclose(colours.numpy(), np.tile([0.5, 0.25, 1.0], (len(positions), 1)),
                               atol=1e-6)  # colour divided by the opacity
    np.testing.assert_array_equal(features.numpy(), positions.numpy())


