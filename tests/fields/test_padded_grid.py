"""Padded grids: a field, a coarse view and an occupancy grid stored in larger arrays behave exactly as the
same grid stored at its own size, and growing them keeps the shapes (so a jitted step compiles once)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.interpolate import RegularGridInterpolator

from frugal_jax.fields.grid import padded, resample_line, resample_plane
from frugal_jax.fields.multiscale import scale_view
from frugal_jax.fields.tensorf import LINE_AXES, PLANE_AXES, TensoRFVM, density_l1, plane_tv
from frugal_jax.render.occupancy import OccupancyGrid, occupied_bounds, padded_points

AABB = np.array([[-1.0, -1.5, -0.5], [1.0, 1.5, 0.5]])
RESO, CAPACITY = (9, 7, 6), (17, 12, 11)


def _pair():
    """The same random field stored exactly and padded to CAPACITY."""
    exact = TensoRFVM(AABB, np.array(RESO), key=jax.random.PRNGKey(3), density_components=(2, 3, 2),
                      app_components=(3, 2, 3), app_dim=4, mlp_width=8, density_shift=0.0, distance_scale=1.0)
    big = TensoRFVM(AABB, np.array(RESO), capacity=np.array(CAPACITY), key=jax.random.PRNGKey(3),
                    density_components=(2, 3, 2), app_components=(3, 2, 3), app_dim=4, mlp_width=8,
                    density_shift=0.0, distance_scale=1.0)
    return exact, big


def _points(n=200, seed=0, aabb=AABB):
    return jax.random.uniform(jax.random.PRNGKey(seed), (n, 3), minval=jnp.asarray(aabb[0]) - 0.1,
                              maxval=jnp.asarray(aabb[1]) + 0.1)  # some outside: both clamp at the border


def test_padded_field_is_the_exact_field():
    exact, big = _pair()
    assert big.density_planes[0].shape == (17, 12, 2) and np.array_equal(big.resolution, RESO)
    for p, q in zip(exact.density_planes + exact.app_planes, big.density_planes + big.app_planes):
        np.testing.assert_array_equal(np.asarray(q[:p.shape[0], :p.shape[1]]), np.asarray(p))
        assert not np.any(np.asarray(q[p.shape[0]:])) and not np.any(np.asarray(q[:, p.shape[1]:]))
    x, d = _points(), jnp.tile(jnp.array([[0.0, 0.6, 0.8]]), (200, 1))
    np.testing.assert_allclose(np.asarray(big.density(x)), np.asarray(exact.density(x)), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(big.rgb(x, d)), np.asarray(exact.rgb(x, d)), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(float(density_l1(big)), float(density_l1(exact)), rtol=1e-6)
    tv = lambda f: float(plane_tv(f.density_planes, f.plane_masks(f.density_planes)))
    np.testing.assert_allclose(tv(big), tv(exact), rtol=1e-6)
    np.testing.assert_allclose(float(big.voxel_size()), np.mean((AABB[1] - AABB[0]) / (np.array(RESO) - 1)), rtol=1e-6)


def test_regularisers_against_numpy_on_the_points_in_use():
    _, big = _pair()
    used = [np.asarray(p)[:RESO[a], :RESO[b]].astype(np.float64) for p, (a, b) in zip(big.density_planes, PLANE_AXES)]
    lines = [np.asarray(l)[:RESO[c]].astype(np.float64) for l, c in zip(big.density_lines, LINE_AXES)]
    l1 = sum(np.abs(p).mean() + np.abs(l).mean() for p, l in zip(used, lines))
    tv = sum(2 * (np.square(np.diff(p, axis=0)).mean() + np.square(np.diff(p, axis=1)).mean()) for p in used)
    np.testing.assert_allclose(float(density_l1(big)), l1, rtol=1e-5)
    np.testing.assert_allclose(float(plane_tv(big.density_planes, big.plane_masks(big.density_planes))), tv, rtol=1e-5)


def test_gradients_never_reach_the_padding():
    _, big = _pair()
    x, d = _points(), jnp.tile(jnp.array([[0.0, 0.6, 0.8]]), (200, 1))

    def loss(f):
        return (jnp.sum(f.density(x)) + jnp.sum(f.rgb(x, d)) + density_l1(f)
                + plane_tv(f.density_planes, f.plane_masks(f.density_planes)))

    grads = eqx.filter_grad(loss)(big)
    for g, (a, b) in zip(grads.density_planes + grads.app_planes, PLANE_AXES + PLANE_AXES):
        g = np.asarray(g)
        assert np.any(g[:RESO[a], :RESO[b]]) and not np.any(g[RESO[a]:]) and not np.any(g[:, RESO[b]:])
    for g, c in zip(grads.density_lines + grads.app_lines, LINE_AXES + LINE_AXES):
        assert not np.any(np.asarray(g)[RESO[c]:])


def test_growing_in_place_matches_scipy_and_keeps_shapes():
    _, big = _pair()
    new = np.array([15, 12, 8])
    up = big.upsample(new)
    assert all(p.shape == q.shape for p, q in zip(jax.tree_util.tree_leaves(up), jax.tree_util.tree_leaves(big)))
    np.testing.assert_array_equal(up.resolution, new)
    for p, q, (a, b) in zip(big.density_planes, up.density_planes, PLANE_AXES):
        old = np.asarray(p)[:RESO[a], :RESO[b]].astype(np.float64)
        axes = (np.linspace(-1, 1, RESO[a]), np.linspace(-1, 1, RESO[b]))
        ga, gb = np.meshgrid(np.linspace(-1, 1, new[a]), np.linspace(-1, 1, new[b]), indexing="ij")
        ref = RegularGridInterpolator(axes, old)(np.stack([ga, gb], -1))
        np.testing.assert_allclose(np.asarray(q)[:new[a], :new[b]], ref, atol=1e-5)
        assert not np.any(np.asarray(q)[new[a]:]) and not np.any(np.asarray(q)[:, new[b]:])
    # the same function of space: an exact-size field upsampled beyond its arrays agrees
    exact, _ = _pair()
    x = _points(seed=1)
    np.testing.assert_allclose(np.asarray(up.density(x)), np.asarray(exact.upsample(new).density(x)), rtol=1e-5,
                               atol=1e-6)


def test_resample_is_one_program_for_every_size():
    plane, line = jnp.ones((10, 8, 2)), jnp.ones((10, 2))
    before = resample_plane._cache_size()
    for src, dst in (((4, 3), (6, 5)), ((6, 5), (10, 8)), ((3, 3), (9, 2))):
        out = resample_plane(plane, jnp.array(src), jnp.array(dst))
        assert out.shape == plane.shape and float(out.sum()) == 2 * dst[0] * dst[1]
        assert float(resample_line(line, jnp.int32(src[0]), jnp.int32(dst[0])).sum()) == 2 * dst[0]
    assert resample_plane._cache_size() == before + 1


def test_coarse_views_of_a_padded_field_are_the_exact_views():
    exact, big = _pair()
    x = _points(seed=2)
    for mode in ("nearest", "bilinear"):
        for f in (2, 3, 4):
            ve, vb = scale_view(exact, f, mode), scale_view(big, f, mode)
            np.testing.assert_array_equal(vb.resolution, ve.resolution)
            np.testing.assert_allclose(np.asarray(vb.aabb), np.asarray(ve.aabb), rtol=1e-6)
            np.testing.assert_allclose(np.asarray(vb.density(x)), np.asarray(ve.density(x)), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(float(vb.voxel_size()), float(ve.voxel_size()), rtol=1e-6)

    # traced: the view follows a resolution that is data inside the compiled function
    traces = []

    @eqx.filter_jit
    def coarse_density(field, x):
        traces.append(1)
        return scale_view(field, 2).density(x)

    for reso in ((9, 7, 6), (13, 9, 10), (17, 12, 11)):
        want = scale_view(exact.upsample(np.array(reso)), 2).density(x)
        np.testing.assert_allclose(np.asarray(coarse_density(big.upsample(np.array(reso)), x)), np.asarray(want),
                                   rtol=1e-5, atol=1e-6)
    assert len(traces) == 1


def test_padded_occupancy_grid_is_the_exact_grid():
    rng = np.random.default_rng(4)
    mask = rng.uniform(size=RESO) < 0.3
    aabb = jnp.asarray(AABB, jnp.float32)
    exact = OccupancyGrid(mask=jnp.asarray(mask), aabb=aabb)
    big = OccupancyGrid(mask=padded(jnp.asarray(mask), CAPACITY), aabb=aabb, shape=jnp.asarray(RESO, jnp.int32))
    x = _points(2000, seed=5)
    np.testing.assert_array_equal(np.asarray(big(x)), np.asarray(exact(x)))
    np.testing.assert_allclose(float(big.fraction), mask.mean(), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(occupied_bounds(big)), np.asarray(occupied_bounds(exact)), rtol=1e-6)
    pts, in_use = padded_points(aabb, jnp.asarray(RESO), CAPACITY)
    assert pts.shape == CAPACITY + (3,) and int(in_use.sum()) == np.prod(RESO)
    np.testing.assert_allclose(np.asarray(pts[RESO[0] - 1, RESO[1] - 1, RESO[2] - 1]), AABB[1], rtol=1e-6)
