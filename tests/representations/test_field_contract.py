"""Every registered scene field meets the `SceneField` contract (`representations.base`)."""

import pytest
import torch

from representations.base import Camera, SceneField, SceneInit
from representations.registry import build_field, field_config_class, registered_fields

WIDTH, HEIGHT = 16, 12


def tiny_init():
    g = torch.Generator().manual_seed(0)
    points = torch.rand(300, 3, generator=g) * 2 - 1
    return SceneInit(torch.full((3,), -1.0), torch.full((3,), 1.0), points, torch.rand(300, 3, generator=g))


def tiny_camera():
    c2w = torch.eye(4)
    c2w[2, 3] = -3.0  # looking along +z at the unit box
    return Camera(20.0, 20.0, WIDTH / 2, HEIGHT / 2, WIDTH, HEIGHT, c2w)


def make(kind):
    torch.manual_seed(0)
    return build_field(kind, field_config_class(kind)(), tiny_init())


@pytest.mark.parametrize("kind", registered_fields())
def test_render_shapes_with_and_without_pixels(kind):
    field = make(kind)
    assert isinstance(field, SceneField)
    d = field.feature_dim
    out = field.render(tiny_camera())
    assert out.rgb.shape == (HEIGHT, WIDTH, 3) and out.feature.shape == (HEIGHT, WIDTH, d)
    assert out.depth.shape == (HEIGHT, WIDTH) and out.opacity.shape == (HEIGHT, WIDTH)
    pixels = torch.tensor([0, 5, WIDTH * HEIGHT - 1, 37])
    sub = field.render(tiny_camera(), pixels)
    assert sub.rgb.shape == (4, 3) and sub.feature.shape == (4, d)
    assert sub.depth.shape == (4,) and sub.opacity.shape == (4,)
    for name in ("rgb", "feature", "depth", "opacity"):
        assert torch.isfinite(getattr(out, name)).all(), name


@pytest.mark.parametrize("kind", registered_fields())
def test_gradients_reach_every_trainable_parameter(kind):
    field = make(kind)
    with torch.no_grad():  # leave symmetric initial values (e.g. isotropic Gaussians ignore rotation)
        for p in field.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(2)))
    out = field.render(tiny_camera())
    field.before_backward(0, out)
    g = torch.Generator().manual_seed(1)
    # A linear loss with random weights: no parameter sits at a stationary point of it.
    loss = sum((value * torch.randn(value.shape, generator=g)).sum()
               for value in (out.rgb, out.feature, out.depth, out.opacity))
    loss.backward()
    names = {name for group in field.param_groups() for name in [group.get("name")]}
    assert all(group["lr"] > 0 for group in field.param_groups()) and None not in names
    for name, p in field.named_parameters():
        if p.requires_grad:
            assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("kind", registered_fields())
def test_state_dict_round_trip(kind):
    field = make(kind)
    optimizer = torch.optim.Adam(field.param_groups(), eps=1e-15)
    camera = tiny_camera()
    for step in range(3):  # change the parameters (and for a splat possibly their number)
        view, pixels = field.training_view(camera, 10_000 + step, torch.Generator().manual_seed(step))
        out = field.render(view, pixels)
        field.before_backward(step, out)
        out.rgb.mean().backward()
        field.after_backward(step, out, optimizer)
        optimizer.step()
        optimizer.zero_grad()
    if kind == "splat":  # simulate densification so the fresh field has another size
        from representations.splat import param_ops
        param_ops.duplicate(field.gaussians, optimizer, torch.arange(field.num_gaussians) < 7)
    fresh = make(kind)
    fresh.load_state_dict(field.state_dict())
    with torch.no_grad():
        a, b = field.render(camera), fresh.render(camera)
    for name in ("rgb", "feature", "depth", "opacity"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), msg=name)
