"""The CPU rasteriser against an independent dense reference (`representations.splat.dense_reference`), on
both of its pair-list paths: the compiled kernel (`compiled.py`) and the pure-torch code."""

import pytest
import torch

from representations.splat import composite as composite_module
from representations.splat.composite import build_pair_list, pixel_box
from representations.splat.dense_reference import dense_rasterize
from representations.splat.projection import project_gaussians
from representations.splat.rasterize import rasterize, rasterize_bands, row_bands

WIDTH, HEIGHT = 20, 16


@pytest.fixture(params=["compiled", "torch"])
def compositor(request, monkeypatch):
    """Runs a test on each pair-list path of the CPU compositor."""
    monkeypatch.setattr(composite_module, "COMPILED_ON_CPU", request.param == "compiled")
    return request.param


@pytest.fixture
def torch_path(monkeypatch):
    """The pure-torch pair list (for tests of its chunking and of its device-generic calls)."""
    monkeypatch.setattr(composite_module, "COMPILED_ON_CPU", False)


def camera(dtype=torch.float32):
    K = torch.tensor([[24.0, 0, 10.5], [0, 26.0, 7.5], [0, 0, 1]], dtype=dtype)
    angle = torch.tensor(0.2, dtype=dtype)
    view = torch.eye(4, dtype=dtype)  # a small rotation about y and a translation
    view[0, 0], view[0, 2], view[2, 0], view[2, 2] = angle.cos(), angle.sin(), -angle.sin(), angle.cos()
    view[:3, 3] = torch.tensor([0.1, -0.05, 0.3], dtype=dtype)
    return view, K


def random_scene(seed, n=40, channels=6, dtype=torch.float32, opacity_max=0.99):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g, dtype=dtype) * 0.5 + torch.tensor([0, 0, 2.5], dtype=dtype)
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = torch.rand(n, 3, generator=g, dtype=dtype) * 0.25 + 0.01
    opacities = torch.rand(n, generator=g, dtype=dtype) * (opacity_max - 0.05) + 0.05
    colors = torch.rand(n, channels, generator=g, dtype=dtype)
    return [t.requires_grad_() for t in (means, quats, scales, opacities, colors)]


def both(params, dtype=torch.float32):
    view, K = camera(dtype)
    image, alpha, depth, _ = rasterize(*params, view, K, WIDTH, HEIGHT)
    return (image, alpha, depth), dense_rasterize(*params, view, K, WIDTH, HEIGHT)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.usefixtures("compositor")
def test_images_features_depth_alpha_match_dense_reference(seed):
    params = random_scene(seed, channels=3 + 8)  # RGB + an 8-dim feature
    ours, reference = both(params)
    assert reference[1].max() > 0.5  # the scene really covers the image
    for name, a, b in zip(("image", "alpha", "depth"), ours, reference):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0, msg=name)


@pytest.mark.usefixtures("compositor")
def test_early_termination_matches_dense_reference():
    # Many nearly opaque layers: most pixels stop well before the last Gaussian.
    params = random_scene(3, n=120, opacity_max=0.99)
    with torch.no_grad():
        params[2].mul_(3.0)
        params[3].clamp_(min=0.9)
    ours, reference = both(params)
    view, K = camera()
    p = project_gaussians(*[t.detach() for t in params[:3]], view, K, WIDTH, HEIGHT)
    pairs = build_pair_list(p["means2d"], p["conics"], params[3].detach(), p["depths"], p["radii"], WIDTH, HEIGHT)
    assert pairs["final_transmittance"].min() < 1e-3  # the stop rule is exercised
    for a, b in zip(ours, reference):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)


@pytest.mark.parametrize("seed", [0, 4])
@pytest.mark.usefixtures("compositor")
def test_gradients_of_every_parameter_match_dense_reference(seed):
    params = random_scene(seed, dtype=torch.float64)
    ours, reference = both(params, torch.float64)
    weights = [torch.randn(t.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(i))
               for i, t in enumerate(reference)]
    grads_ours = torch.autograd.grad(sum((o * w).sum() for o, w in zip(ours, weights)), params)
    grads_ref = torch.autograd.grad(sum((r * w).sum() for r, w in zip(reference, weights)), params)
    for name, a, b in zip(("means", "quats", "scales", "opacities", "colors"), grads_ours, grads_ref):
        assert b.abs().max() > 0, name
        torch.testing.assert_close(a, b, atol=1e-4, rtol=0, msg=name)


@pytest.mark.usefixtures("compositor")
def test_float32_gradients_close_to_dense_reference():
    params = random_scene(5)
    ours, reference = both(params)
    loss_ours = sum(o.square().sum() for o in ours)
    loss_ref = sum(r.square().sum() for r in reference)
    for a, b in zip(torch.autograd.grad(loss_ours, params), torch.autograd.grad(loss_ref, params)):
        torch.testing.assert_close(a, b, atol=1e-4 * max(1.0, float(b.abs().max())), rtol=0)


@pytest.mark.usefixtures("compositor")
def test_gradcheck_float64_tiny():
    params = random_scene(7, n=3, channels=2, dtype=torch.float64, opacity_max=0.8)
    view, K = camera(torch.float64)

    def render(*tensors):
        image, alpha, depth, _ = rasterize(*tensors, view, K, 8, 6)
        return image, alpha, depth

    K = K.clone()
    K[0, 2], K[1, 2], K[0, 0], K[1, 1] = 4.0, 3.0, 6.0, 6.0
    assert torch.autograd.gradcheck(render, tuple(params), eps=1e-6, atol=1e-5)


@pytest.mark.usefixtures("torch_path")
def test_chunked_pair_list_equals_single_chunk():
    params = [t.detach() for t in random_scene(8, n=80)]
    view, K = camera()
    p = project_gaussians(*params[:3], view, K, WIDTH, HEIGHT)
    args = (p["means2d"], p["conics"], params[3], p["depths"], p["radii"], WIDTH, HEIGHT)
    single, chunked = build_pair_list(*args, chunk_pairs=10**9), build_pair_list(*args, chunk_pairs=7)
    for key in ("pix", "rank", "t_pix", "t_rank"):
        assert torch.equal(single[key], chunked[key]), key
    for key in ("weight", "final_transmittance", "t_weight"):
        torch.testing.assert_close(single[key], chunked[key], atol=1e-6, rtol=0)


@pytest.mark.usefixtures("compositor")
def test_degenerate_gaussians_stay_finite():
    _, K = camera()
    view = torch.eye(4)  # world = camera coordinates
    means = torch.tensor([[0.0, 0.0, -1.0],   # behind the camera
                          [0.0, 0.0, 0.01],   # exactly at the near plane: culled
                          [0.1, 0.0, 2.0],    # zero-size scale
                          [0.2, 0.1, 2.0], [0.2, 0.1, 2.0],  # coincident means
                          [30.0, 0.0, 2.0],   # far outside the frustum
                          [0.0, 0.0, 0.0101]])  # just in front of the near plane: huge footprint
    means = means.requires_grad_()
    quats = torch.tensor([[1.0, 0, 0, 0]] * 7).requires_grad_()
    scales = torch.tensor([[0.2] * 3, [0.2] * 3, [0.0] * 3, [0.1] * 3, [0.1] * 3, [0.5] * 3,
                           [0.001] * 3]).requires_grad_()
    opacities = torch.full((7,), 0.7).requires_grad_()
    colors = torch.rand(7, 4).requires_grad_()
    params = [means, quats, scales, opacities, colors]
    image, alpha, depth, meta = rasterize(*params, view, K, WIDTH, HEIGHT)
    reference = dense_rasterize(*params, view, K, WIDTH, HEIGHT)
    for a, b in zip((image, alpha, depth), reference):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0)
    assert int(meta["radii"][0].max()) == 0 and int(meta["radii"][1].max()) == 0
    grads = torch.autograd.grad(image.sum() + alpha.sum() + depth.sum(), params)
    assert all(torch.isfinite(g).all() for g in grads)
    assert grads[0][3].abs().sum() > 0  # coincident Gaussians still receive gradients


def test_bad_input_is_rejected():
    params = [t.detach() for t in random_scene(0, n=4)]
    view, K = camera()
    with pytest.raises(ValueError, match="quats"):
        rasterize(params[0], params[1][:, :3], *params[2:], view, K, WIDTH, HEIGHT)
    with pytest.raises(ValueError, match="colors"):
        rasterize(*params[:4], params[4][:2], view, K, WIDTH, HEIGHT)
    bad = params[0].clone()
    bad[1, 2] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        rasterize(bad, *params[1:], view, K, WIDTH, HEIGHT)
    with pytest.raises(ValueError, match="opacities"):
        rasterize(*params[:3], params[3] + 2, params[4], view, K, WIDTH, HEIGHT)
    with pytest.raises(ValueError, match="backend"):
        rasterize(*params, view, K, WIDTH, HEIGHT, backend="vulkan")
    with pytest.raises(ValueError, match="CUDA"):
        rasterize(*params, view, K, WIDTH, HEIGHT, backend="gsplat")


@pytest.mark.usefixtures("compositor")
def test_image_over_65536_pixels_matches_dense_reference():
    # Pixel keys no longer fit 16 bits here, so the pair list takes the general stable sort.
    width, height = 272, 256
    params = random_scene(9, n=12, channels=3)
    view, _ = camera()
    K = torch.tensor([[300.0, 0, 136.0], [0, 300.0, 128.0], [0, 0, 1]])
    image, alpha, depth, _ = rasterize(*params, view, K, width, height)
    reference = dense_rasterize(*params, view, K, width, height)
    assert reference[1].max() > 0.5
    for name, a, b in zip(("image", "alpha", "depth"), (image, alpha, depth), reference):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=0, msg=name)


@pytest.mark.usefixtures("torch_path")
def test_device_generic_torch_path_equals_numpy_path(monkeypatch):
    # On CUDA the compositor uses torch's sort/nonzero/repeat_interleave; on a CPU numpy's.
    params = random_scene(10, n=80, dtype=torch.float64)
    view, K = camera(torch.float64)

    def render_and_grads():
        outputs = rasterize(*params, view, K, WIDTH, HEIGHT)[:3]
        loss = sum((o * (i + 1)).sum() for i, o in enumerate(outputs))
        return [o.detach() for o in outputs], torch.autograd.grad(loss, params)

    fast = render_and_grads()
    monkeypatch.setattr(composite_module, "NUMPY_ON_CPU", False)
    generic = render_and_grads()
    for a, b in zip(fast[0] + list(fast[1]), generic[0] + list(generic[1])):
        assert torch.equal(a, b)


@pytest.mark.usefixtures("compositor")
def test_feature_channels_can_leave_the_geometry_alone():
    # with geometry_channels = 3, the geometry's gradient is that of the first three channels (and depth)
    # alone, and every channel's colour gradient is unchanged
    viewmat, K = camera(torch.float64)
    params = random_scene(5, channels=6, dtype=torch.float64)
    weights = torch.rand(HEIGHT, WIDTH, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(1))

    def gradients(colors_used, geometry_channels, weight):
        means, quats, scales, opacities, colors = (p.detach().clone().requires_grad_() for p in params)
        image, alpha, depth, _ = rasterize(means, quats, scales, opacities, colors[:, :colors_used], viewmat, K, WIDTH,
                                           HEIGHT, geometry_channels=geometry_channels)
        ((image * weight[..., :colors_used]).sum() + alpha.sum() + depth.sum()).backward()
        return means.grad, quats.grad, scales.grad, opacities.grad, colors.grad

    detached = gradients(6, 3, weights)
    rgb_only = gradients(3, None, weights)
    full = gradients(6, None, weights)
    for a, b in zip(detached[:4], rgb_only[:4]):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(detached[4], full[4])
    assert not torch.allclose(full[0], rgb_only[0])  # the features did move the means before


def test_finite_values_whose_sum_overflows_are_accepted():
    # the finiteness check sums first; an overflowing sum of finite entries must not read as NaN
    from representations.splat.rasterize import _check_inputs

    params = [t.detach() for t in random_scene(0, n=4)]
    view, K = camera()
    colors = torch.full_like(params[4], 3e38)
    _check_inputs(*params[:4], colors, view, K, WIDTH, HEIGHT)
    colors[0, 0] = float("inf")
    with pytest.raises(ValueError, match="colors contains NaN or infinite"):
        _check_inputs(*params[:4], colors, view, K, WIDTH, HEIGHT)


@pytest.mark.usefixtures("compositor")
def test_rows_composite_exactly_those_rows_of_the_whole_image():
    params = random_scene(3, n=60)
    view, K = camera()
    image, alpha, depth, _ = rasterize(*params, view, K, WIDTH, HEIGHT)
    for rows in [(0, 5), (5, 6), (6, HEIGHT)]:
        band, band_alpha, band_depth, _ = rasterize(*params, view, K, WIDTH, HEIGHT, rows=rows)
        torch.testing.assert_close(band, image[rows[0]:rows[1]], rtol=0, atol=1e-6)
        torch.testing.assert_close(band_alpha, alpha[rows[0]:rows[1]], rtol=0, atol=1e-6)
        torch.testing.assert_close(band_depth, depth[rows[0]:rows[1]], rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="rows must satisfy"):
        rasterize(*params, view, K, WIDTH, HEIGHT, rows=(4, 4))


@pytest.mark.parametrize("geometry_channels", [None, 3])
@pytest.mark.usefixtures("compositor")
def test_a_banded_render_trains_as_the_whole_image(geometry_channels):
    # rasterize_bands: the whole image's image, alpha, depth and every parameter's gradient (and the projected
    # means' gradient that densification reads), each band composited again in the backward
    view, K = camera(torch.float64)
    weights = [torch.randn(*shape, dtype=torch.float64, generator=torch.Generator().manual_seed(i))
               for i, shape in enumerate([(HEIGHT, WIDTH, 6), (HEIGHT, WIDTH), (HEIGHT, WIDTH)])]

    def trained(banded):
        params = random_scene(6, n=60, dtype=torch.float64)
        projected = project_gaussians(*params[:3], view, K, WIDTH, HEIGHT)
        projected["means2d"].retain_grad()
        bands = row_bands(projected, WIDTH, HEIGHT, max_pairs=300)
        assert len(bands) > 2
        render = rasterize_bands if banded else rasterize
        extra = (bands, projected, geometry_channels) if banded else ()
        outputs = render(*params, view, K, WIDTH, HEIGHT, *extra, **(
            {} if banded else {"projected": projected, "geometry_channels": geometry_channels}))
        sum((output * weight).sum() for output, weight in zip(outputs[:3], weights)).backward()
        return outputs[:3], [p.grad for p in params] + [outputs[3]["means2d"].grad]

    (whole, whole_grads), (banded, banded_grads) = trained(False), trained(True)
    for a, b in zip(banded, whole):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-9)
    for name, a, b in zip(("means", "quats", "scales", "opacities", "colors", "means2d"), banded_grads, whole_grads):
        assert b.abs().max() > 0, name
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9, msg=name)


def test_row_bands_cover_the_image_within_the_pair_budget():
    params = random_scene(4, n=60)
    view, K = camera()
    projected = project_gaussians(*[t.detach() for t in params[:3]], view, K, WIDTH, HEIGHT)
    assert row_bands(projected, WIDTH, HEIGHT) == [(0, HEIGHT)]  # a small image: one band
    bands = row_bands(projected, WIDTH, HEIGHT, max_pairs=300)
    assert bands[0][0] == 0 and bands[-1][1] == HEIGHT and len(bands) > 2
    assert all(a[1] == b[0] for a, b in zip(bands, bands[1:]))  # consecutive, no gap
    # each band holds at most the budget of candidate pairs (or is a single row)
    pairs_of = lambda start, stop: sum(  # noqa: E731
        int(((torch.arange(HEIGHT) + 0.5 - y).abs() <= ry)[start:stop].sum()) * int(
            ((torch.arange(WIDTH) + 0.5 - x).abs() <= rx).sum())
        for (x, y), (rx, ry) in zip(projected["means2d"].tolist(), projected["radii"].tolist()) if rx > 0 and ry > 0)
    assert all(pairs_of(start, stop) <= 300 or stop - start == 1 for start, stop in bands)


def test_a_pixel_box_holds_the_pixel_centres_within_the_radii_of_the_mean():
    # the one box of `row_bands` and of the pair list, against a direct test of every pixel centre: random means
    # (some off the image) and means on and between the centres (the box's edges fall exactly on a centre)
    g = torch.Generator().manual_seed(5)
    means2d = torch.cat([torch.rand(300, 2, generator=g) * torch.tensor([WIDTH + 16.0, HEIGHT + 16.0]) - 8,
                         torch.randint(-3, WIDTH + 3, (60, 2), generator=g) / torch.tensor([1.0, 2.0]) + 0.5])
    radii = torch.randint(1, 7, (means2d.shape[0], 2), generator=g, dtype=torch.int32)
    x0, x1, y0, y1 = pixel_box(means2d, radii, WIDTH, HEIGHT)
    for first, last, axis, size in ((x0, x1, 0, WIDTH), (y0, y1, 1, HEIGHT)):
        index = torch.arange(size)
        inside = (index[None] + 0.5 - means2d[:, axis:axis + 1].double()).abs() <= radii[:, axis:axis + 1]
        assert torch.equal((index[None] >= first[:, None]) & (index[None] <= last[:, None]), inside)
        assert ((first >= 0) & (first <= size) & (last >= -1) & (last <= size - 1)).all()  # clamped to the image
        assert (~inside.any(1)).any() and inside.any(1).any()  # boxes off the image and on it
