"""Densification, pruning and opacity reset keep the parameters and the Adam state consistent."""

import math

import pytest
import torch

from representations.base import SceneInit
from representations.splat import param_ops
from representations.splat.config import SplatConfig
from representations.splat.field import build_splat_field
from representations.splat.strategy import DefaultStrategy


def tiny_field(n=30, **overrides):
    g = torch.Generator().manual_seed(0)
    points = torch.rand(n, 3, generator=g) * 2 - 1
    init = SceneInit(torch.full((3,), -1.0), torch.full((3,), 1.0), points, torch.rand(n, 3, generator=g))
    return build_splat_field(SplatConfig(feature_dim=4, sh_degree=1, **overrides), init)


def adam_with_state(field):
    optimizer = torch.optim.Adam(field.param_groups(), eps=1e-15)
    for p in field.parameters():
        p.grad = torch.randn_like(p)
    optimizer.step()
    for p in field.parameters():
        p.grad = None
    return optimizer


def assert_consistent(field, optimizer):
    n = field.num_gaussians
    params = dict(field.gaussians.items())
    for group in optimizer.param_groups:
        (p,) = group["params"]
        assert p is params[group["name"]], group["name"]
        assert p.shape[0] == n
        state = optimizer.state[p]
        assert state["exp_avg"].shape == p.shape and state["exp_avg_sq"].shape == p.shape
    assert len(optimizer.state) == len(params)


def test_duplicate_split_remove_carry_adam_moments_row_by_row():
    field = tiny_field()
    optimizer = adam_with_state(field)
    means_before = field.gaussians["means"].detach().clone()
    moment_before = optimizer.state[field.gaussians["means"]]["exp_avg"].clone()
    mask = torch.zeros(30, dtype=torch.bool)
    mask[[2, 5]] = True
    param_ops.duplicate(field.gaussians, optimizer, mask)
    assert field.num_gaussians == 32
    assert torch.equal(field.gaussians["means"][30:], means_before[[2, 5]])
    moment = optimizer.state[field.gaussians["means"]]["exp_avg"]
    assert torch.equal(moment[:30], moment_before) and (moment[30:] == 0).all()
    assert_consistent(field, optimizer)

    split_mask = torch.zeros(32, dtype=torch.bool)
    split_mask[0] = True
    log_scale_0 = field.gaussians["log_scales"][0].detach().clone()
    param_ops.split(field.gaussians, optimizer, split_mask, torch.Generator().manual_seed(0))
    assert field.num_gaussians == 33
    torch.testing.assert_close(field.gaussians["log_scales"][-2:], (log_scale_0 - math.log(1.6)).expand(2, 3))
    assert_consistent(field, optimizer)

    remove_mask = torch.zeros(33, dtype=torch.bool)
    remove_mask[:3] = True
    param_ops.remove(field.gaussians, optimizer, remove_mask)
    assert field.num_gaussians == 30
    assert_consistent(field, optimizer)
    # The optimiser still steps every parameter.
    for p in field.parameters():
        p.grad = torch.ones_like(p)
    before = field.gaussians["features"].detach().clone()
    optimizer.step()
    assert not torch.equal(before, field.gaussians["features"])


def fake_meta(field, grad_scale):
    n = field.num_gaussians
    means2d = torch.zeros(n, 2, requires_grad=True)
    (means2d * grad_scale).sum().backward()
    return {"means2d": means2d, "radii": torch.ones(n, 2, dtype=torch.int32), "width": 100, "height": 80}


def test_growth_on_schedule_small_duplicate_large_split():
    strategy = DefaultStrategy(refine_start_iter=0, refine_every=10, reset_every=10_000)
    field = tiny_field()
    optimizer = adam_with_state(field)
    with torch.no_grad():
        field.gaussians["log_scales"][:10] = math.log(1e-4)   # small: duplicated
        field.gaussians["log_scales"][10:20] = math.log(1.0)  # large (> 0.01 * scene scale): split
        field.gaussians["log_scales"][20:] = math.log(1e-4)
    state = strategy.initialize_state(30, scene_scale=math.sqrt(3))
    grad_scale = torch.zeros(30, 2)
    grad_scale[:20] = 1.0  # high screen-space gradient for the first 20 only
    report = strategy.step_post_backward(field.gaussians, optimizer, state, 5, fake_meta(field, grad_scale))
    assert report["duplicated"] == 0 and field.num_gaussians == 30  # not a refine step
    report = strategy.step_post_backward(field.gaussians, optimizer, state, 10, fake_meta(field, grad_scale))
    assert report["duplicated"] == 10 and report["split"] == 10
    assert field.num_gaussians == 30 + 10 + 10
    assert state["grad2d"].shape == (50,) and (state["grad2d"] == 0).all()
    assert_consistent(field, optimizer)


def test_growth_stops_at_max_gaussians_and_says_so_once():
    strategy = DefaultStrategy(refine_start_iter=0, refine_every=10, reset_every=10_000, max_gaussians=36)
    field = tiny_field()
    optimizer = adam_with_state(field)
    with torch.no_grad():
        field.gaussians["log_scales"][:] = math.log(1e-4)  # all small: duplicated
    state = strategy.initialize_state(30, scene_scale=math.sqrt(3))
    grad_scale = torch.zeros(30, 2)
    grad_scale[:20] = 1.0  # 20 would grow; room for 6
    with pytest.warns(UserWarning, match=r"max_gaussians=36: 14 Gaussians that would grow did not"):
        report = strategy.step_post_backward(field.gaussians, optimizer, state, 10, fake_meta(field, grad_scale))
    assert report["duplicated"] == 6 and field.num_gaussians == 36 and state["capped"] == 14
    assert_consistent(field, optimizer)


def test_prune_low_opacity_and_reset_fires():
    strategy = DefaultStrategy(refine_start_iter=0, refine_every=10, reset_every=20, grow_grad2d=1e9)
    field = tiny_field()
    optimizer = adam_with_state(field)
    with torch.no_grad():
        field.gaussians["opacity_logits"][:4] = -10.0  # opacity < 0.005
        field.gaussians["opacity_logits"][4:] = 3.0
    state = strategy.initialize_state(30, scene_scale=1.0)
    report = strategy.step_post_backward(field.gaussians, optimizer, state, 10, fake_meta(field, torch.zeros(30, 2)))
    assert report["pruned"] == 4 and field.num_gaussians == 26
    assert_consistent(field, optimizer)
    report = strategy.step_post_backward(field.gaussians, optimizer, state, 20, fake_meta(field, torch.zeros(26, 2)))
    assert report["reset"] == 1
    opacity = torch.sigmoid(field.gaussians["opacity_logits"])
    assert opacity.max() <= 0.01 + 1e-6
    assert (optimizer.state[field.gaussians["opacity_logits"]]["exp_avg"] == 0).all()
    assert_consistent(field, optimizer)


def test_field_hooks_densify_and_decay_means_lr():
    from representations.base import Camera

    field = tiny_field(n=200, strategy=DefaultStrategy(refine_start_iter=0, refine_every=2, grow_grad2d=0.0))
    optimizer = torch.optim.Adam(field.param_groups(), eps=1e-15)
    c2w = torch.eye(4)
    c2w[2, 3] = -3.0
    camera = Camera(30.0, 30.0, 12.0, 10.0, 24, 20, c2w)
    for step in range(1, 5):
        out = field.render(camera)
        field.before_backward(step, out)
        (out.rgb.sum() + out.feature.sum()).backward()
        field.after_backward(step, out, optimizer)
        optimizer.step()
        optimizer.zero_grad()
    assert field.num_gaussians > 200  # grown at steps 2 and 4 (every Gaussian passes a 0 threshold)
    assert_consistent(field, optimizer)
    lr = next(g["lr"] for g in optimizer.param_groups if g["name"] == "means")
    assert math.isclose(lr, field.means_lr(4)) and field.means_lr(30000) < field.means_lr(0) / 50
    assert field.resolution_factor(0) == 0.25 and field.resolution_factor(10**6) == 1.0
    small, pixels = field.training_view(camera, 0, torch.Generator())
    assert (small.width, small.height, pixels) == (6, 5, None)


def test_the_feature_rate_decays_only_when_asked():
    constant = tiny_field()
    assert constant.features_lr(0) == constant.features_lr(10_000) == constant.config.lr_features
    decaying = tiny_field(lr_features=5e-2, lr_features_final=5e-4, lr_features_decay_steps=100)
    assert decaying.features_lr(0) == pytest.approx(5e-2) and decaying.features_lr(50) == pytest.approx(5e-3)
    assert decaying.features_lr(100) == pytest.approx(5e-4) and decaying.features_lr(1000) == pytest.approx(5e-4)


def test_densification_and_pruning_make_every_tensor_on_the_parameters_device():
    # the parameters on the CPU while new tensors default to torch's meta device: a tensor made without the
    # parameters' device mixes devices and fails here, as it would on a user's GPU (where the default is the CPU)
    strategy = DefaultStrategy(refine_start_iter=0, refine_every=10, reset_every=20)
    field = tiny_field()
    optimizer = adam_with_state(field)
    with torch.no_grad():
        field.gaussians["log_scales"][:10] = math.log(1e-4)   # duplicated
        field.gaussians["log_scales"][10:20] = math.log(1.0)  # split
        field.gaussians["opacity_logits"][20:24] = -10.0      # pruned
    grad_scale = torch.zeros(30, 2)
    grad_scale[:20] = 1.0
    meta = fake_meta(field, grad_scale)
    no_gradient = {**meta, "means2d": torch.zeros(30, 2)}
    state = strategy.initialize_state(30, scene_scale=math.sqrt(3), device=field.gaussians["means"].device)
    with torch.device("meta"):
        report = strategy.step_post_backward(field.gaussians, optimizer, state, 10, meta)
        assert (report["duplicated"], report["split"], report["pruned"]) == (10, 10, 4)
        later = strategy.step_post_backward(field.gaussians, optimizer, state, 20, no_gradient)  # a reset
    assert later["reset"] == 1 and field.num_gaussians == 46
    assert all(p.device.type == "cpu" for p in field.parameters())
    assert state["grad2d"].device.type == "cpu" and state["count"].shape == (46,)
    assert_consistent(field, optimizer)
