"""Occupancy grid lookup, dilation and compaction against NumPy."""

import jax.numpy as jnp
import numpy as np

from frugal_jax.render.occupancy import OccupancyGrid, compact, dilate, evaluate_compacted, occupied_bounds
from scipy import ndimage


def test_compaction_gathers_every_selected_entry_and_counts_overflow():
    rng = np.random.default_rng(0)
    sel = rng.random(1000) < 0.3
    c = compact(jnp.asarray(sel), 500)
    n = int(sel.sum())
    assert int(c.count) == n and int(c.overflow) == 0
    np.testing.assert_array_equal(np.asarray(c.index)[:n], np.nonzero(sel)[0])
    small = compact(jnp.asarray(sel), 100)
    assert int(small.overflow) == n - 100


def test_evaluate_compacted_equals_dense_evaluation_on_selected():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(200, 3)).astype(np.float32)
    sel = rng.random(200) < 0.5
    c = compact(jnp.asarray(sel), 150)
    out = evaluate_compacted(lambda p: jnp.sum(p ** 2, -1), c, 200, jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(out), np.where(sel, (x ** 2).sum(-1), 0.0), rtol=1e-6)


def test_dilate_matches_scipy_binary_dilation():
    rng = np.random.default_rng(2)
    m = rng.random((9, 7, 8)) < 0.05
    ours = np.asarray(dilate(jnp.asarray(m)))
    ref = ndimage.binary_dilation(m, structure=np.ones((3, 3, 3)))
    np.testing.assert_array_equal(ours, ref)


def test_grid_lookup_nearest_point_and_bounds():
    m = np.zeros((5, 5, 5), bool)
    m[1, 2, 3] = True
    grid = OccupancyGrid(mask=jnp.asarray(m), aabb=jnp.array([[-1.0, -1, -1], [1.0, 1, 1]]))
    # grid point (1,2,3) sits at (-0.5, 0, 0.5)
    pts = jnp.array([[-0.5, 0.0, 0.5], [-0.4, 0.1, 0.6], [0.5, 0.0, 0.5], [3.0, 0.0, 0.0]])
    np.testing.assert_array_equal(np.asarray(grid(pts)), [True, True, False, False])
    np.testing.assert_allclose(np.asarray(occupied_bounds(grid)), [[-0.5, 0.0, 0.5], [-0.5, 0.0, 0.5]])
    empty = OccupancyGrid(mask=jnp.zeros((3, 3, 3), bool), aabb=grid.aabb)
    np.testing.assert_allclose(np.asarray(occupied_bounds(empty)), np.asarray(grid.aabb))
