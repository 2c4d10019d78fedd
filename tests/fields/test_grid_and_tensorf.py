"""Plane/line interpolation against SciPy, TensoRF grid growth and shrinking."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy.interpolate import RegularGridInterpolator

from frugal_jax.fields.grid import positional_encoding, resize_plane, sample_line, sample_plane
from frugal_jax.fields.tensorf import TensoRFVM, resolution_from_voxels


def test_sample_plane_matches_scipy_bilinear():
    rng = np.random.default_rng(0)
    plane = rng.normal(size=(7, 5, 3))
    ab = rng.uniform(-1, 1, size=(100, 2))
    ref = RegularGridInterpolator((np.linspace(-1, 1, 7), np.linspace(-1, 1, 5)), plane)(ab)
    np.testing.assert_allclose(np.asarray(sample_plane(jnp.asarray(plane, jnp.float32), jnp.asarray(ab))), ref,
                               atol=1e-5)


def test_sample_line_matches_numpy_interp_and_clamps():
    rng = np.random.default_rng(1)
    line = rng.normal(size=(9, 2))
    c = np.concatenate([rng.uniform(-1, 1, 50), [-1.0, 1.0, -3.0, 3.0]])
    ref = np.stack([np.interp(np.clip(c, -1, 1), np.linspace(-1, 1, 9), line[:, r]) for r in range(2)], -1)
    np.testing.assert_allclose(np.asarray(sample_line(jnp.asarray(line, jnp.float32), jnp.asarray(c))), ref,
                               atol=1e-5)


def test_resize_plane_keeps_values_at_shared_points():
    rng = np.random.default_rng(2)
    plane = jnp.asarray(rng.normal(size=(5, 4, 2)), jnp.float32)
    up = resize_plane(plane, 9, 7)  # every old point is a new point (corners aligned, 2x - 1)
    np.testing.assert_allclose(np.asarray(up[::2, ::2]), np.asarray(plane), atol=1e-6)


def test_positional_encoding_layout():
    x = jnp.array([[0.3, -1.2]])
    pe = np.asarray(positional_encoding(x, 3))
    freqs = [1, 2, 4]
    expect_sin = [np.sin(f * v) for v in (0.3, -1.2) for f in freqs]
    np.testing.assert_allclose(pe[0, :6], expect_sin, atol=1e-6)
    assert pe.shape == (1, 12)


def _field(reso=(8, 6, 5)):
    return TensoRFVM(np.array([[-1.0, -1.5, -0.5], [1.0, 1.5, 0.5]]), np.array(reso), key=jax.random.PRNGKey(0),
                     density_components=(2, 2, 2), app_components=(3, 3, 3), app_dim=4, mlp_width=8)


def test_vm_density_is_the_sum_of_plane_line_products():
    f = _field()
    x = jnp.array([[0.2, -0.4, 0.1], [-0.9, 1.2, -0.3]])
    xn = np.asarray(f.normalize(x))
    feat = 0.0
    for p, l, (a, b), c in zip(f.density_planes, f.density_lines, ((0, 1), (0, 2), (1, 2)), (2, 1, 0)):
        gp = RegularGridInterpolator((np.linspace(-1, 1, p.shape[0]), np.linspace(-1, 1, p.shape[1])), np.asarray(p))
        pl = gp(xn[:, [a, b]])
        li = np.stack([np.interp(xn[:, c], np.linspace(-1, 1, l.shape[0]), np.asarray(l)[:, r])
                       for r in range(l.shape[1])], -1)
        feat = feat + (pl * li).sum(-1)
    expect = np.log1p(np.exp(feat - 10.0)) * 25.0
    np.testing.assert_allclose(np.asarray(f.density(x)), expect, rtol=1e-4)


def test_shrink_is_exact_and_upsample_keeps_the_function_at_old_points():
    f = _field()
    small = f.shrink(np.array([[-0.3, -0.2, -0.1], [0.6, 1.0, 0.4]]))
    assert np.all(np.asarray(small.aabb[0]) <= [-0.3, -0.2, -0.1]) and np.all(np.asarray(small.aabb[1]) >= [0.6, 1.0, 0.4])
    x = jax.random.uniform(jax.random.PRNGKey(1), (64, 3), minval=small.aabb[0], maxval=small.aabb[1])
    np.testing.assert_allclose(np.asarray(small.density(x)), np.asarray(f.density(x)), rtol=1e-5)
    up = f.upsample(2 * f.resolution - 1)
    xs = jnp.stack(jnp.meshgrid(*[jnp.linspace(f.aabb[0, i], f.aabb[1, i], int(r)) for i, r in
                                  enumerate(f.resolution)], indexing="ij"), -1).reshape(-1, 3)
    np.testing.assert_allclose(np.asarray(up.density(xs)), np.asarray(f.density(xs)), rtol=1e-4, atol=1e-6)


def test_resolution_from_voxels_fills_the_box_with_cubes():
    reso = resolution_from_voxels(64 ** 3, np.array([[-1, -1, -1], [1, 1, 1.0]]))
    np.testing.assert_array_equal(reso, [64, 64, 64])
    reso = resolution_from_voxels(1000, np.array([[0, 0, 0], [2, 1, 0.5]]))
    assert abs(np.prod(reso) - 1000) / 1000 < 0.5 and reso[0] > reso[1] > reso[2]
