"""Properties of the Lorentz geometry, checked against geoopt as an independent oracle."""

import math

import geoopt
import numpy as np
import pytest
import torch

from hyperbolic import lorentz

DTYPES = [torch.float32, torch.float64]
CURVATURES = [0.5, 1.0, 2.0]
SHAPES = [(7,), (3, 5)]


def random_tangent(shape, dim=6, scale=2.0, dtype=torch.float64, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return (scale * torch.randn(*shape, dim, generator=generator, dtype=torch.float64)).to(dtype)


def tolerance(dtype):
    return 1e-4 if dtype == torch.float32 else 1e-9


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("c", CURVATURES)
@pytest.mark.parametrize("shape", SHAPES)
def test_log_inverts_exp_and_dist0_is_the_tangent_norm(dtype, c, shape):
    v = random_tangent(shape, scale=1.0, dtype=dtype)  # below the boundary for every c here
    x = lorentz.expmap0(v, c=c)
    assert x.shape == v.shape and x.dtype == dtype
    torch.testing.assert_close(lorentz.logmap0(x, c=c), v, rtol=tolerance(dtype) * 10, atol=tolerance(dtype) * 10)
    torch.testing.assert_close(lorentz.dist0(x, c=c), v.norm(dim=-1), rtol=tolerance(dtype) * 10,
                               atol=tolerance(dtype) * 10)


@pytest.mark.parametrize("c", CURVATURES)
def test_points_lie_on_the_hyperboloid(c):
    x = lorentz.expmap0(random_tangent((20,)), c=c)
    torch.testing.assert_close(lorentz.inner(x, x, c=c), torch.full((20,), -1.0 / c, dtype=torch.float64))


@pytest.mark.parametrize("c", CURVATURES)
def test_expmap0_clamps_at_the_boundary(c):
    v = random_tangent((10,), scale=50.0)
    x = lorentz.expmap0(v, c=c)
    torch.testing.assert_close(lorentz.dist0(x, c=c), torch.full((10,), lorentz.BOUNDARY_RADIUS / math.sqrt(c),
                                                                  dtype=torch.float64))
    direction = torch.nn.functional.cosine_similarity(x, v, dim=-1)
    torch.testing.assert_close(direction, torch.ones(10, dtype=torch.float64))
    assert lorentz.BOUNDARY_RADIUS == pytest.approx(math.asinh(2**15)) == pytest.approx(11.0904, abs=1e-4)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("c", CURVATURES)
def test_distance_is_a_metric(dtype, c):
    x = lorentz.expmap0(random_tangent((12,), seed=1, dtype=dtype), c=c)
    distances = lorentz.pairwise_dist(x, x, c=c)
    assert distances.dtype == dtype
    torch.testing.assert_close(distances, distances.T)
    assert distances.diagonal().abs().max() < 1e-3
    triangle = distances[:, None, :] <= distances[:, :, None] + distances[None, :, :] + 1e-4
    assert triangle.all()
    # the matrix-product form resolves near-coincident pairs to ~sqrt(1e-16 |x|^2) (its docstring); the
    # rounding of the product differs between BLAS kernels, so the bound is allowed with a factor of 4
    resolution = max(1e-4, 4 * math.sqrt(1e-16) * float(x.double().norm(dim=-1).max()))
    torch.testing.assert_close(lorentz.dist(x[:, None], x[None], c=c), distances, rtol=1e-4, atol=resolution)


@pytest.mark.parametrize("c", CURVATURES)
def test_distance_agrees_with_geoopt(c):
    # geoopt's hyperboloid is <x,x> = -k with the time coordinate first: k = 1/c in our convention.
    manifold = geoopt.Lorentz(k=1.0 / c)
    v, w = random_tangent((15,), scale=1.0, seed=2), random_tangent((15,), scale=1.0, seed=3)
    x, y = lorentz.expmap0(v, c=c), lorentz.expmap0(w, c=c)

    def full(point):
        return torch.cat([lorentz.time_component(point, c=c)[..., None], point], dim=-1)

    torch.testing.assert_close(lorentz.dist(x, y, c=c), manifold.dist(full(x), full(y)), rtol=1e-7, atol=1e-7)
    tangent = torch.cat([torch.zeros(15, 1, dtype=torch.float64), v], dim=-1)
    torch.testing.assert_close(full(x), manifold.expmap0(tangent), rtol=1e-7, atol=1e-7)
    torch.testing.assert_close(lorentz.logmap0(x, c=c), manifold.logmap0(full(x))[..., 1:], rtol=1e-7, atol=1e-7)


def test_distance_stays_accurate_near_the_boundary_in_float32():
    v = random_tangent((8,), scale=1.0, seed=4)
    direction = v / v.norm(dim=-1, keepdim=True)
    x = lorentz.expmap0(10.9 * direction).float()
    y = lorentz.expmap0(10.95 * direction).float()
    torch.testing.assert_close(lorentz.dist(x, y), torch.full((8,), 0.05), rtol=2e-3, atol=2e-3)
    assert lorentz.dist(x, x).abs().max() < 1e-6


@pytest.mark.parametrize("c", CURVATURES)
def test_geodesic_samples_lie_on_one_geodesic_equally_spaced(c):
    v = random_tangent((4,), scale=1.0, seed=5)
    x = lorentz.expmap0(lorentz.to_boundary(v, c=c), c=c)  # a rendered feature sits on the boundary
    steps = 20
    samples = lorentz.geodesic_to_origin(x, steps, c=c)  # (4, steps, D)
    assert samples.shape == (4, steps, 6)
    # on the hyperboloid up to the float64 rounding of terms of size x_t^2
    residual = (lorentz.inner(samples, samples, c=c) + 1.0 / c).abs()
    assert (residual <= 1e-12 * lorentz.time_component(samples, c=c).pow(2)).all()
    # boundary first, x itself is the first sample
    torch.testing.assert_close(samples[:, 0], x)
    radii = lorentz.dist0(samples, c=c)
    spacing = 11.1 / (steps * math.sqrt(c))
    expected = spacing * torch.arange(steps - 1, 0, -1, dtype=torch.float64).expand(4, -1)
    torch.testing.assert_close(radii[:, 1:], expected)
    # one geodesic through the origin: every sample is on x's ray, consecutive distances add up
    directions = torch.nn.functional.normalize(samples, dim=-1)
    torch.testing.assert_close(directions, torch.nn.functional.normalize(x, dim=-1)[:, None].expand_as(directions))
    gaps = lorentz.dist(samples[:, :-1], samples[:, 1:], c=c)
    torch.testing.assert_close(gaps[:, 1:], torch.full_like(gaps[:, 1:], spacing))


def test_geodesic_includes_an_interior_point_exactly_and_extrapolates_beyond_it():
    v = torch.tensor([[3.0, 4.0]], dtype=torch.float64)  # dist0 = 5
    x = lorentz.expmap0(v)
    samples = lorentz.geodesic_to_origin(x, 20)[0]
    radii = lorentz.dist0(samples)
    assert torch.isclose(radii, torch.tensor(5.0, dtype=torch.float64)).sum() == 1
    assert radii[0] == pytest.approx(lorentz.BOUNDARY_RADIUS)
    assert (radii[:-1] > radii[1:]).all()


def test_exterior_angle_is_zero_on_the_ray_and_grows_off_it():
    parent = lorentz.expmap0(torch.tensor([[2.0, 0.0, 0.0]], dtype=torch.float64))
    on_ray = lorentz.expmap0(torch.tensor([[4.0, 0.0, 0.0]], dtype=torch.float64))
    assert float(lorentz.exterior_angle(parent, on_ray)) < 1e-3
    angles = []
    for tilt in [0.2, 0.5, 1.0, 2.0]:
        child = lorentz.expmap0(torch.tensor([[4.0 * math.cos(tilt), 4.0 * math.sin(tilt), 0.0]], dtype=torch.float64))
        angles.append(float(lorentz.exterior_angle(parent, child)))
    assert all(a < b for a, b in zip(angles, angles[1:]))
    toward_origin = lorentz.expmap0(torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))
    assert float(lorentz.exterior_angle(parent, toward_origin)) == pytest.approx(math.pi, abs=1e-3)


@pytest.mark.parametrize("c", CURVATURES)
def test_exterior_angle_matches_the_tangent_space_angle(c):
    # independent computation: angle between log_x(y) and the outward radial direction at x, in ambient
    # Minkowski coordinates (time first)
    x = lorentz.expmap0(random_tangent((10,), scale=1.0, seed=6), c=c)
    y = lorentz.expmap0(random_tangent((10,), scale=1.0, seed=7), c=c)

    def full(point):
        return torch.cat([lorentz.time_component(point, c=c)[..., None], point], dim=-1)

    def minkowski(a, b):
        return (a[..., 1:] * b[..., 1:]).sum(-1) - a[..., 0] * b[..., 0]

    fx, fy = full(x), full(y)
    origin = torch.zeros_like(fx)
    origin[..., 0] = 1 / math.sqrt(c)
    toward_y = fy + c * minkowski(fx, fy)[..., None] * fx
    outward = -(origin + c * minkowski(fx, origin)[..., None] * fx)
    cosine = minkowski(toward_y, outward) / torch.sqrt(minkowski(toward_y, toward_y) * minkowski(outward, outward))
    torch.testing.assert_close(lorentz.exterior_angle(x, y, c=c), torch.acos(cosine), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(lorentz.pairwise_exterior_angle(x, y, c=c).diagonal(), torch.acos(cosine),
                               rtol=1e-6, atol=1e-6)


def test_to_boundary_keeps_direction_and_reaches_the_boundary():
    v = random_tangent((5,), seed=8)
    pushed = lorentz.to_boundary(v)
    torch.testing.assert_close(pushed.norm(dim=-1), torch.full((5,), lorentz.BOUNDARY_RADIUS, dtype=torch.float64))
    torch.testing.assert_close(torch.nn.functional.normalize(pushed, dim=-1), torch.nn.functional.normalize(v, dim=-1))


DEGENERATE = {
    "zero": torch.zeros(2, 4),
    "tiny": torch.full((2, 4), 1e-12),
    "boundary": lorentz.to_boundary(torch.ones(2, 4)),
    "beyond": 40.0 * torch.ones(2, 4),
}


@pytest.mark.parametrize("case", sorted(DEGENERATE))
@pytest.mark.parametrize("dtype", DTYPES)
def test_gradients_are_finite_at_degenerate_points(case, dtype):
    v = DEGENERATE[case].to(dtype).clone().requires_grad_()
    functions = {
        "expmap0": lambda t: lorentz.expmap0(t),
        "logmap0": lambda t: lorentz.logmap0(lorentz.expmap0(t)),
        "time_component": lambda t: lorentz.time_component(lorentz.expmap0(t)),
        "inner": lambda t: lorentz.inner(lorentz.expmap0(t), lorentz.expmap0(t)),
        "dist_coincident": lambda t: lorentz.dist(lorentz.expmap0(t), lorentz.expmap0(t)),
        "dist_to_origin_point": lambda t: lorentz.dist(lorentz.expmap0(t), torch.zeros_like(t)),
        "pairwise_dist": lambda t: lorentz.pairwise_dist(lorentz.expmap0(t), lorentz.expmap0(t)),
        "dist0": lambda t: lorentz.dist0(lorentz.expmap0(t)),
        "exterior_angle": lambda t: lorentz.exterior_angle(lorentz.expmap0(t), lorentz.expmap0(t)),
        "pairwise_exterior_angle": lambda t: lorentz.pairwise_exterior_angle(lorentz.expmap0(t), lorentz.expmap0(t)),
        "to_boundary": lambda t: lorentz.to_boundary(t),
        "geodesic_to_origin": lambda t: lorentz.geodesic_to_origin(lorentz.expmap0(t), 5),
    }
    for name, function in functions.items():
        v.grad = None
        value = function(v)
        assert torch.isfinite(value).all(), name
        value.sum().backward()
        assert v.grad is not None and torch.isfinite(v.grad).all(), name


def lorentz_point(direction, distance, c):
    """Space components of the point at hyperbolic `distance` from the origin along `direction`."""
    direction = np.asarray(direction, dtype=np.float64)
    return direction / np.linalg.norm(direction) * math.sinh(math.sqrt(c) * distance) / math.sqrt(c)


@pytest.mark.parametrize("c", [0.5, 1.0, 2.0])
def test_poincare_ball_radius_is_tanh_of_half_the_distance(c):
    for distance in (0.05, 0.7, 3.0, 8.0):
        point = lorentz_point([1.0, -2.0, 0.5], distance, c)
        radius = np.linalg.norm(lorentz.to_poincare(torch.from_numpy(point), c=c).numpy())
        assert radius == pytest.approx(math.tanh(math.sqrt(c) * distance / 2), rel=1e-12)
        assert float(lorentz.dist0(torch.from_numpy(point), c=c)) == pytest.approx(distance, rel=1e-12)
        expected_radius = lorentz.poincare_radius(torch.tensor(distance, dtype=torch.float64), c=c)
        assert float(expected_radius) == pytest.approx(radius, rel=1e-12)


@pytest.mark.parametrize("c", [0.5, 1.0, 2.0])
def test_poincare_ball_is_an_isometry(c):
    # distances in the unit ball (scaled by 1/sqrt(c)) equal the Lorentz distances
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(2, 50, 4)) * 1.5
    p, q = lorentz.to_poincare(torch.from_numpy(x), c=c).numpy(), lorentz.to_poincare(torch.from_numpy(y), c=c).numpy()
    ball = np.arccosh(1 + 2 * ((p - q) ** 2).sum(-1) / ((1 - (p**2).sum(-1)) * (1 - (q**2).sum(-1))))
    expected = lorentz.dist(torch.from_numpy(x), torch.from_numpy(y), c=c).numpy()
    np.testing.assert_allclose(ball / math.sqrt(c), expected, rtol=1e-6)
