"""Lifting per-pixel values onto a splat's Gaussians (`GaussianField.lift`, `SplatField.splat_back`)."""

import contextlib
import math

import pytest
import torch

from representations.base import Camera, RenderOutput, has_gaussians
from representations.registry import build_field, field_config_class, kind_has_gaussians, registered_fields
from representations.splat.config import SplatConfig
from representations.splat.field import SplatField
from representations.splat.gaussians import Gaussians

WIDTH, HEIGHT, DIM = 16, 12, 4


def camera(y: float = 0.0) -> Camera:
    c2w = torch.eye(4)
    c2w[1, 3], c2w[2, 3] = y, -3.0  # looking along +z at the origin from 3 units away
    return Camera(20.0, 20.0, WIDTH / 2, HEIGHT / 2, WIDTH, HEIGHT, c2w)


def hand_built_field() -> SplatField:
    """Three small opaque Gaussians: one left of the image centre, one right of it, one behind the cameras."""
    config = SplatConfig(feature_dim=DIM, densify=False)
    n, bases = 3, (config.sh_degree + 1) ** 2 - 1
    gaussians = Gaussians(
        means=torch.tensor([[-0.6, 0.0, 0.0], [0.6, 0.0, 0.0], [0.0, 0.0, -6.0]]),
        quats=torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1), log_scales=torch.full((n, 3), math.log(0.05)),
        opacity_logits=torch.full((n,), 2.0), sh0=torch.zeros(n, 1, 3), shN=torch.zeros(n, bases, 3),
        features=torch.randn(n, DIM, generator=torch.Generator().manual_seed(0)))
    return SplatField(config, gaussians, scene_scale=1.0)


def two_regions(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Values (H, W, D): a on the left half, b on the right; weight 1 except an unsupervised top row."""
    values = torch.empty(HEIGHT, WIDTH, DIM)
    values[:, : WIDTH // 2], values[:, WIDTH // 2:] = a, b
    weight = torch.ones(HEIGHT, WIDTH)
    weight[0] = 0.0
    return values, weight


def test_a_gaussian_that_only_covers_one_region_gets_its_value():
    field = hand_built_field()
    a, b = torch.tensor([1.0, 2.0, 3.0, 4.0]), torch.tensor([-5.0, 0.5, 0.0, 8.0])
    views = [(camera(y), *two_regions(a, b)) for y in (0.0, 0.1, -0.1)]
    features, weight, _ = field.lift(views)
    torch.testing.assert_close(features[0], a)
    torch.testing.assert_close(features[1], b)
    assert weight[0] > 0 and weight[1] > 0


def test_a_gaussian_no_view_sees_gets_the_origin_and_weight_zero():
    field = hand_built_field()
    values, weight = two_regions(torch.ones(DIM), -torch.ones(DIM))
    features, total, _ = field.lift([(camera(), values, weight)])
    assert total[2] == 0 and total[0] > 0
    assert torch.equal(features[2], torch.zeros(DIM)) and torch.isfinite(features).all()
    empty, none, nothing = field.lift([])  # no views at all: every Gaussian unseen, features defined
    assert (none == 0).all() and torch.equal(empty, torch.zeros_like(field.learned_features()))
    assert (nothing == 0).all()


def tiny_splat() -> SplatField:
    g = torch.Generator().manual_seed(1)
    points = torch.rand(200, 3, generator=g) * 2 - 1
    from representations.base import SceneInit

    init = SceneInit(torch.full((3,), -1.0), torch.full((3,), 1.0), points, torch.rand(200, 3, generator=g))
    torch.manual_seed(0)
    return build_field("splat", SplatConfig(feature_dim=DIM), init)


def random_views(count: int) -> list[tuple[Camera, torch.Tensor, torch.Tensor]]:
    g = torch.Generator().manual_seed(2)
    return [(camera(0.2 * k - 0.3), torch.randn(HEIGHT, WIDTH, DIM, generator=g),
             (torch.rand(HEIGHT, WIDTH, generator=g) > 0.3).float()) for k in range(count)]


def test_the_lift_does_not_depend_on_the_order_of_views():
    field, views = tiny_splat(), random_views(4)
    forward, w_forward, v_forward = field.lift(views)
    backward, w_backward, v_backward = field.lift(views[::-1])
    torch.testing.assert_close(forward, backward, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(w_forward, w_backward, atol=1e-6, rtol=1e-6)
    assert torch.equal(v_forward, v_backward)
    # the visibility of the same passes: the running maximum of each view's visibility, every pixel
    expected = torch.stack([field.visibility(view_camera) for view_camera, _, _ in views]).amax(0)
    assert torch.equal(v_forward, expected) and (expected > 0).any()


def test_splat_back_is_the_transpose_of_rendering():
    # <render(colours), values> = <colours, splat_back(values)> for any colours
    field, (cam, values, _) = tiny_splat(), random_views(1)[0]
    colours = torch.randn(field.num_gaussians, DIM, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        field.gaussians["features"].copy_(colours)
        rendered = field.render(cam).feature
    left = (rendered * values).sum()
    right = (colours * field.splat_back(cam, values)).sum()
    torch.testing.assert_close(left, right, rtol=1e-4, atol=1e-4)


def test_the_lift_minimises_the_per_gaussian_anchor():
    from openhype.stages.training import anchor_loss

    field, views = tiny_splat(), random_views(3)
    features, weight, _ = field.lift(views)
    with torch.no_grad():
        field.gaussians["features"].copy_(features)
    total = 0.0
    for cam, values, mask in views:
        out = field.render(cam, feature_energy=True)
        supervised = mask > 0
        total = total + anchor_loss(out, supervised, values[supervised]).sum()
    (grad,) = torch.autograd.grad(total, field.gaussians["features"])
    seen = weight > 1e-3
    assert seen.sum() > 10
    assert grad[seen].abs().max() < 1e-3 * weight[seen].max()


def test_lifted_features_are_kept_in_the_state_and_sized_with_it():
    field = hand_built_field()
    assert field.lifted_features() is None
    features, weight, _ = field.lift([(camera(), *two_regions(torch.ones(DIM), torch.zeros(DIM)))])
    field.set_lifted_features(features, weight)
    fresh = SplatField(SplatConfig(feature_dim=DIM, densify=False), field.to_gaussians(), 1.0)
    fresh.load_state_dict(field.state_dict())
    torch.testing.assert_close(fresh.lifted_features()[0], features)
    with pytest.raises(ValueError):
        field.set_lifted_features(features[:2], weight[:2])
    old = {k: v for k, v in field.state_dict().items() if k not in ("lifted", "lift_weight")}
    fresh.load_state_dict(old)  # a field saved before lifting existed: loads, never lifted
    assert fresh.lifted_features() is None


@pytest.mark.parametrize("kind", registered_fields())
def test_the_registry_flag_says_which_fields_have_gaussians(kind):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    from representations.base import SceneInit

    init = SceneInit(torch.full((3,), -1.0), torch.full((3,), 1.0), torch.rand(50, 3, generator=g) * 2 - 1,
                     torch.rand(50, 3, generator=g))
    assert has_gaussians(build_field(kind, field_config_class(kind)(), init)) == kind_has_gaussians(kind)


@pytest.mark.parametrize("compiled_pairs", [True, False])
def test_visibility_is_each_gaussians_largest_alpha_t(compiled_pairs, monkeypatch):
    # against the dense reference rasteriser (no shared code) with one-hot colours: channel i of pixel p is w_i(p)
    from representations.splat import composite
    from representations.splat.dense_reference import dense_rasterize

    monkeypatch.setattr(composite, "COMPILED_ON_CPU", compiled_pairs)
    field = tiny_splat()
    means, quats, scales, opacities = field._activated()
    for view in (camera(), camera(0.3)):
        image, _, _ = dense_rasterize(means.detach(), quats.detach(), scales.detach(), opacities.detach(),
                                      torch.eye(field.num_gaussians), view.world_to_camera, view.intrinsics,
                                      WIDTH, HEIGHT)
        expected = image.reshape(-1, field.num_gaussians).amax(0)
        largest = field.visibility(view)
        torch.testing.assert_close(largest, expected, atol=1e-5, rtol=0)
        assert (expected > 0.05).sum() > 10 and expected.min() < 0.02  # clearly visible ones and faint ones


def test_the_lift_records_each_gaussians_visibility(tmp_path):
    from openhype.stages.lifting import visibility

    field = tiny_splat()
    views = [camera(), camera(0.3)]
    largest = visibility(field, views)
    torch.testing.assert_close(largest, torch.maximum(field.visibility(views[0]), field.visibility(views[1])))
    features, weight, _ = field.lift(random_views(2))
    field.set_lifted_features(features, weight, largest)
    again = tiny_splat()
    again.load_state_dict(field.state_dict())
    assert torch.equal(again.lifted_visibility(), largest)
    field.set_lifted_features(features, weight)  # not recorded
    assert field.lifted_visibility() is None


def test_a_large_image_is_composited_in_bands_with_the_same_results(monkeypatch):
    from representations.splat import rasterize as rasterize_module

    field = hand_built_field()
    generator = torch.Generator().manual_seed(1)
    values, per_gaussian = torch.randn(HEIGHT, WIDTH, DIM, generator=generator), torch.randn(3, 2, generator=generator)
    whole_camera = camera(0.1)
    with torch.no_grad():
        whole = field.render(whole_camera)
    expected = (field.splat_back(whole_camera, values), field.visibility(whole_camera),
                field.composite_values(whole_camera, per_gaussian))
    assert field.bands(whole_camera) == [None]
    monkeypatch.setattr(rasterize_module, "MAX_BAND_PAIRS", 1)  # a band a row
    assert len(field.bands(whole_camera)) > 2
    with torch.no_grad():
        banded = field.render(whole_camera)
    for name in ("rgb", "feature", "depth", "opacity"):
        torch.testing.assert_close(getattr(banded, name), getattr(whole, name), rtol=0, atol=1e-6)
    torch.testing.assert_close(field.splat_back(whole_camera, values), expected[0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(field.visibility(whole_camera), expected[1], rtol=0, atol=0)
    for got, want in zip(field.composite_values(whole_camera, per_gaussian), expected[2]):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-6)


def test_a_large_image_trains_in_bands_with_the_same_gradients(monkeypatch):
    # a render with gradients composites its bands again in the backward: the whole image's loss, every
    # parameter's gradient and the projected means' gradient densification reads
    from representations.splat import rasterize as rasterize_module

    whole_camera = camera(0.1)
    target = torch.rand(HEIGHT, WIDTH, 3 + DIM + 2, generator=torch.Generator().manual_seed(2))

    def step() -> tuple[RenderOutput, list[torch.Tensor]]:
        field = hand_built_field()
        out = field.render(whole_camera, feature_energy=True)
        out.extras["means2d"].retain_grad()  # as densification does (`DefaultStrategy.step_pre_backward`)
        rendered = torch.cat([out.rgb, out.feature, out.depth[..., None], out.opacity[..., None]], -1)
        ((rendered - target).abs().mean() + out.extras["feature_energy"].mean()).backward()
        return out, [parameter.grad for parameter in field.gaussians.values()] + [out.extras["means2d"].grad]

    whole, whole_grads = step()
    monkeypatch.setattr(rasterize_module, "MAX_BAND_PAIRS", 1)  # a band a row
    banded, banded_grads = step()
    assert banded.extras["meta"]["bands"] > 2 and "bands" not in whole.extras["meta"]
    for name in ("rgb", "feature", "depth", "opacity"):
        torch.testing.assert_close(getattr(banded, name), getattr(whole, name), rtol=0, atol=1e-6)
    for a, b in zip(banded_grads, whole_grads):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert sum(float(grad.abs().sum()) for grad in whole_grads) > 0


def test_a_banded_view_projects_its_gaussians_once(monkeypatch):
    # every banded pass (render without gradients, splat_back with and without visibility, visibility,
    # composite_values) composites all its bands from the one projection that chose them
    from representations.splat import field as field_module
    from representations.splat import rasterize as rasterize_module

    field, whole_camera = hand_built_field(), camera(0.1)
    values, per_gaussian = torch.ones(HEIGHT, WIDTH, DIM), torch.ones(3, 2)
    monkeypatch.setattr(rasterize_module, "MAX_BAND_PAIRS", 1)  # a band a row
    assert len(field.bands(whole_camera)) > 2
    calls = []

    def counted(project):
        def wrapper(*args, **kwargs):
            calls.append(project.__module__)
            return project(*args, **kwargs)
        return wrapper

    for module in (field_module, rasterize_module):
        monkeypatch.setattr(module, "project_gaussians", counted(module.project_gaussians))
    passes = {"render": lambda: field.render(whole_camera),
              "splat_back": lambda: field.splat_back(whole_camera, values),
              "splat_back(visibility)": lambda: field.splat_back(whole_camera, values, visibility=True),
              "visibility": lambda: field.visibility(whole_camera),
              "composite_values": lambda: field.composite_values(whole_camera, per_gaussian)}
    for name, run in passes.items():
        calls.clear()
        with torch.no_grad() if name == "render" else contextlib.nullcontext():
            run()
        assert len(calls) == 1, f"{name} projected {len(calls)} times"


def test_under_gsplat_the_visibility_pass_is_banded_as_on_the_cpu(monkeypatch):
    # gsplat keeps no per-pair weights, so the visibility runs on the torch path on the GPU: banded there too (here
    # the field is told it renders under gsplat; the torch path runs on the CPU), with the whole image's maxima
    from representations.splat import field as field_module
    from representations.splat import rasterize as rasterize_module

    field, whole_camera = hand_built_field(), camera(0.1)
    whole = field.visibility(whole_camera)
    monkeypatch.setattr(rasterize_module, "MAX_BAND_PAIRS", 1)  # a band a row
    monkeypatch.setattr(field_module, "uses_gsplat", lambda backend, device: True)
    passes = []

    def counted(*args):
        passes.append(args[8])  # rows
        return rasterize_visibility(*args)

    rasterize_visibility = field_module.rasterize_visibility
    monkeypatch.setattr(field_module, "rasterize_visibility", counted)
    assert field.bands(whole_camera) == [None]  # gsplat tiles the renders
    torch.testing.assert_close(field.visibility(whole_camera), whole, rtol=0, atol=0)
    assert len(passes) > 2 and None not in passes
