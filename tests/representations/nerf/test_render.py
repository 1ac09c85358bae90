"""The NeRF renderer: weights, a density slab, empty-space skipping, shapes and finiteness.

All fields here are tiny and run eagerly (compile=False) so the tests take seconds.
"""

from __future__ import annotations

import math

import pytest
import torch

from representations.base import Camera, SceneInit
from representations.nerf.config import NerfConfig
from representations.nerf.field import NerfField
from representations.nerf.rendering import compute_weights


def tiny_config(**overrides) -> NerfConfig:
    settings = dict(feature_dim=8, rays_per_batch=256, num_levels=4, features_per_level=2,
                    log2_table_size=12, base_resolution=4, max_resolution=32, density_hidden_dim=16,
                    geometry_feature_dim=7, color_hidden_dim=16, feature_num_levels=2,
                    feature_features_per_level=2, feature_log2_table_size=10, feature_max_resolution=16,
                    feature_hidden_dim=16, samples_per_diagonal=96, occupancy_resolution=16,
                    occupancy_probe_fraction=1.0, compile=False, render_chunk=64, bounds_margin=0.0)
    settings.update(overrides)
    return NerfConfig(**settings)


def look_at(eye, target, width=16, height=12, focal=14.0) -> Camera:
    """An OpenCV camera at `eye` looking at `target` (world z up)."""
    eye, target = torch.tensor(eye, dtype=torch.float32), torch.tensor(target, dtype=torch.float32)
    forward = target - eye
    forward = forward / forward.norm()
    up = torch.tensor([0.0, 0.0, 1.0]) if abs(float(forward[2])) < 0.9 else torch.tensor([0.0, 1.0, 0.0])
    right = torch.linalg.cross(forward, up)
    right = right / right.norm()
    down = torch.linalg.cross(forward, right)
    c2w = torch.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, forward, eye
    return Camera(focal, focal, width / 2, height / 2, width, height, c2w)


def room_init(points: bool = False) -> SceneInit:
    bounds_min, bounds_max = -torch.ones(3), torch.ones(3)
    if not points:
        return SceneInit(bounds_min, bounds_max)
    generator = torch.Generator().manual_seed(1)
    wall_points = torch.rand(4000, 3, generator=generator) * 2 - 1
    axis = torch.randint(0, 3, (4000,), generator=generator)
    wall_points[torch.arange(4000), axis] = torch.sign(wall_points[torch.arange(4000), axis]) * 0.95
    return SceneInit(bounds_min, bounds_max, wall_points)


def room_color(origins: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
    """Colour seen along rays from inside the cube [-0.95, 0.95]^3 with textured walls: (R, 3)."""
    t_exit = ((0.95 * torch.sign(directions) - origins) / directions).amin(dim=-1)
    hit = origins + directions * t_exit.unsqueeze(-1)
    return 0.5 + 0.4 * torch.sin(3.0 * hit + torch.tensor([0.0, 1.0, 2.0]))


def test_weights_sum_to_at_most_one():
    generator = torch.Generator().manual_seed(0)
    sigmas = torch.rand(64, 40, generator=generator) * torch.logspace(-3, 4, 64).unsqueeze(-1)
    deltas = torch.rand(64, 40, generator=generator) * 0.1
    weights = compute_weights(sigmas, deltas)
    assert torch.isfinite(weights).all() and (weights >= 0).all()
    total = weights.sum(dim=-1)
    assert (total <= 1.0 + 1e-6).all()
    # ... and equal to the opacity 1 - exp(-sum sigma delta).
    assert torch.allclose(total, 1 - torch.exp(-(sigmas * deltas).sum(dim=-1)), atol=1e-5)


@pytest.mark.parametrize("sigma", [0.5, 4.0, 40.0])
def test_density_slab_gives_expected_opacity_and_depth(sigma):
    """Rays straight down +x through a slab x in [0.2, 0.6] of constant density."""
    field = NerfField(tiny_config(samples_per_diagonal=3000, use_occupancy_grid=False), room_init())
    start, end = 0.2, 0.6

    def slab_density(positions):
        inside = (positions[:, 0] >= start) & (positions[:, 0] < end)
        return inside.float() * sigma, torch.zeros(len(positions), field.config.geometry_feature_dim)

    field.density = slab_density
    # Camera at x = -0.8 looking along +x: the central rays are nearly parallel to the x axis.
    camera = look_at([-0.8, 0.0, 0.0], [1.0, 0.0, 0.0], width=2, height=2, focal=400.0)
    with torch.no_grad():
        out = field.render(camera)
    cos = 1.0 / math.sqrt(1 + 2 * (0.5 / 400.0) ** 2)  # pixel rays are slightly oblique
    thickness = (end - start) / cos
    expected_opacity = 1 - math.exp(-sigma * thickness)
    near = (start + 0.8) / cos
    # Mean termination distance in the slab given termination: t0 + 1/s - L e^{-sL} / (1 - e^{-sL}).
    expected_depth = near + 1 / sigma - thickness * math.exp(-sigma * thickness) / (1 - math.exp(-sigma * thickness))
    step = field.step_size
    assert torch.allclose(out.opacity, torch.full_like(out.opacity, expected_opacity), atol=2 * sigma * step + 1e-4)
    # depth is camera z: the distance along the ray times its cosine to the optical axis
    assert torch.allclose(out.depth, torch.full_like(out.depth, expected_depth * cos), atol=2 * step)


def sphere_color(origins: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
    """Rays (R, 3) against a textured sphere of radius 0.5 at the origin on black: colours (R, 3)."""
    b = (origins * directions).sum(-1)
    disc = b * b - (origins * origins).sum(-1) + 0.25
    t = -b - disc.clamp(min=0).sqrt()
    hit = origins + directions * t.unsqueeze(-1)
    color = 0.55 + 0.35 * torch.sin(4.0 * hit + torch.tensor([0.0, 1.0, 2.0]))
    return torch.where((disc > 0).unsqueeze(-1), color, torch.zeros_like(color))


def orbit_cameras(count: int) -> list[Camera]:
    """Cameras outside the box [-1, 1]^3 on a circle, looking at the sphere."""
    return [look_at([2.5 * math.cos(2 * math.pi * i / count), 2.5 * math.sin(2 * math.pi * i / count),
                     0.6 * math.sin(3.0 * i)], [0.0, 0.0, 0.0], focal=10.0) for i in range(count)]


def train_briefly(field: NerfField, steps: int) -> None:
    """A few steps of the shared loop's protocol (render, backward, hooks, Adam) on the sphere."""
    optimizer = torch.optim.Adam(field.param_groups(), eps=1e-15)
    generator = torch.Generator().manual_seed(0)
    cameras = orbit_cameras(8)
    for step in range(steps):
        camera, pixels = field.training_view(cameras[step % len(cameras)], step, generator)
        origins, directions = camera.rays(pixels)
        out = field.render(camera, pixels)
        loss = ((out.rgb - sphere_color(origins, directions)) ** 2).mean()
        field.before_backward(step, out)
        loss.backward()
        field.after_backward(step, out, optimizer)
        optimizer.step()
        optimizer.zero_grad()


def test_empty_space_skipping_keeps_the_image():
    torch.manual_seed(0)  # the networks' initialisation draws from the global RNG: reproducible
    field = NerfField(tiny_config(occupancy_update_every=8, rays_per_batch=192, samples_per_diagonal=64,
                                  lr_encoding=3e-2, lr_network=3e-2), room_init())
    train_briefly(field, 96)
    field.update_occupancy()
    assert field.occupancy.occupied_fraction < 0.9, "the grid should skip some space"
    camera = look_at([0.4, -2.4, 0.3], [0.0, 0.0, 0.0], focal=10.0)  # a view between the training views
    with torch.no_grad():
        skipped = field.render(camera)
        field.config.use_occupancy_grid = False
        full = field.render(camera)
    assert full.opacity.max() > 0.5, "the trained sphere should be visible"
    assert (skipped.extras["samples_per_ray"] < full.extras["samples_per_ray"]).any()
    for name in ("rgb", "feature", "opacity"):
        difference = (getattr(skipped, name) - getattr(full, name)).abs().max()
        assert difference <= 1e-3, f"{name} changed by {difference}"


def test_render_shapes_and_finiteness():
    field = NerfField(tiny_config(), room_init())
    camera = look_at([0.0, 0.0, 0.0], [1.0, 0.2, 0.0])
    image = field.render(camera)
    assert image.rgb.shape == (12, 16, 3) and image.feature.shape == (12, 16, 8)
    assert image.depth.shape == (12, 16) and image.opacity.shape == (12, 16)
    batch = field.render(camera, torch.tensor([0, 5, 191]))
    assert batch.rgb.shape == (3, 3) and batch.feature.shape == (3, 8)
    assert batch.depth.shape == (3,) and batch.opacity.shape == (3,)
    for out in (image, batch):
        for value in (out.rgb, out.feature, out.depth, out.opacity):
            assert torch.isfinite(value).all()
    # The ray batch matches the same pixels of the whole image (no-grad renders are deterministic).
    with torch.no_grad():
        again = field.render(camera)
        rows = field.render(camera, torch.tensor([0, 5, 191]))
    assert torch.allclose(again.rgb.reshape(-1, 3)[[0, 5, 191]], rows.rgb, atol=1e-6)


def test_degenerate_rays_stay_finite():
    """Rays that miss the box, an all-empty grid and zero density give zeros, not nan."""
    field = NerfField(tiny_config(), room_init())
    away = look_at([3.0, 0.0, 0.0], [6.0, 0.0, 0.0])  # outside the box, looking away
    with torch.no_grad():
        missed = field.render(away)
        field.occupancy.occupied.fill_(False)
        empty = field.render(look_at([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]))
        field.occupancy.fill()
        field.density = lambda x: (torch.zeros(len(x)), torch.zeros(len(x), field.config.geometry_feature_dim))
        transparent = field.render(look_at([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]))
    for out in (missed, empty, transparent):
        for value in (out.rgb, out.feature, out.depth, out.opacity):
            assert torch.isfinite(value).all()
        assert out.opacity.abs().max() == 0 and out.rgb.abs().max() == 0 and out.depth.abs().max() == 0


def test_every_parameter_gets_a_gradient_and_state_round_trips():
    field = NerfField(tiny_config(), room_init(points=True))
    out = field.render(look_at([0.0, 0.0, 0.0], [1.0, 0.3, 0.1]), torch.arange(0, 192, 3))
    (out.rgb.sum() + out.feature.sum()).backward()
    names = [name for name, parameter in field.named_parameters() if parameter.grad is None
             or parameter.grad.abs().sum() == 0]
    assert names == []
    field.occupancy.occupied[0, 0, 0] = False
    copy = NerfField(tiny_config(), room_init())
    copy.load_state_dict(field.state_dict())
    assert torch.equal(copy.occupancy.occupied, field.occupancy.occupied)
    camera = look_at([0.0, 0.0, 0.0], [1.0, -0.2, 0.1])
    with torch.no_grad():
        assert torch.equal(copy.render(camera).rgb, field.render(camera).rgb)


def test_the_feature_rate_decays_only_when_asked():
    from representations.base import SceneInit
    from representations.nerf.config import NerfConfig
    from representations.nerf.field import NerfField

    init = SceneInit(torch.full((3,), -1.0), torch.full((3,), 1.0))
    small = dict(num_levels=2, log2_table_size=8, feature_num_levels=2, feature_log2_table_size=8)
    constant = NerfField(NerfConfig(**small), init)
    assert constant.feature_lr(0) == constant.feature_lr(5000) == constant.config.lr_feature
    decaying = NerfField(NerfConfig(**small, lr_feature=1e-2, lr_feature_final=1e-4, lr_feature_decay_steps=100), init)
    assert decaying.feature_lr(50) == pytest.approx(1e-3) and decaying.feature_lr(500) == pytest.approx(1e-4)
