"""`Camera`: rays and the back-projection of camera-z depth (`representations.base`)."""

import math

import torch

from representations.base import Camera


def turned_camera() -> Camera:
    angle = 0.7
    c2w = torch.eye(4)
    c2w[:3, :3] = torch.tensor([[math.cos(angle), 0.0, math.sin(angle)], [0.0, 1.0, 0.0],
                                [-math.sin(angle), 0.0, math.cos(angle)]])
    c2w[:3, 3] = torch.tensor([0.5, -1.0, 2.0])
    return Camera(30.0, 28.0, 9.5, 6.0, 20, 14, c2w)


def test_points_at_depth_project_back_to_their_pixel_centres_at_that_z():
    camera = turned_camera()
    depth = torch.linspace(0.5, 4.0, camera.width * camera.height)
    points = camera.points_at_depth(depth)
    in_camera = points @ camera.world_to_camera[:3, :3].T + camera.world_to_camera[:3, 3]
    torch.testing.assert_close(in_camera[:, 2], depth)
    pixels = torch.arange(camera.width * camera.height)
    cols, rows = (pixels % camera.width).float(), (pixels // camera.width).float()
    torch.testing.assert_close(in_camera[:, 0] / in_camera[:, 2] * camera.fx + camera.cx, cols + 0.5)
    torch.testing.assert_close(in_camera[:, 1] / in_camera[:, 2] * camera.fy + camera.cy, rows + 0.5)


def test_points_at_depth_lie_on_the_pixels_rays():
    camera = turned_camera()
    pixels = torch.tensor([0, 17, 150, camera.width * camera.height - 1])
    depth = torch.tensor([1.0, 2.0, 0.25, 3.0])
    origins, directions = camera.rays(pixels)
    points = camera.points_at_depth(depth, pixels)
    along = ((points - origins) * directions).sum(-1, keepdim=True)
    torch.testing.assert_close(points, origins + along * directions)
    # camera z is the distance along the ray times the ray's cosine to the optical axis
    torch.testing.assert_close(along[:, 0] * (directions @ camera.camera_to_world[:3, 2]), depth)
