"""Occupancy (alpha-mask) grids and compaction of occupied samples into a static budget.

The field's cost should follow what the scene occupies, not the box: samples are
tested against a boolean voxel grid, the occupied ones gathered into a fixed
budget (static shape, so the step stays jitted), evaluated, and scattered back.
Samples beyond the budget are not evaluated; their number is returned as
``overflow`` so the caller reports it and grows the budget.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp


class OccupancyGrid(eqx.Module):
    """Boolean voxel grid over a box. ``mask`` (X, Y, Z) bool; ``aabb`` (2, 3); grid points on the box corners."""

    mask: jax.Array
    aabb: jax.Array

    def __call__(self, points):
        """Occupied flags (...,) for world points (..., 3); outside the box is empty."""
        inside, idx = nearest_grid_point(points, self.aabb, self.mask.shape)
        return inside & self.mask[idx[..., 0], idx[..., 1], idx[..., 2]]

    @property
    def fraction(self):
        """Occupied fraction of the voxels."""
        return jnp.mean(self.mask.astype(jnp.float32))


def nearest_grid_point(points, aabb, shape):
    """Whether world points (..., 3) lie in the box ``aabb``, and the (..., 3) index of their nearest
    point of the grid of ``shape`` spanning the box corner to corner (:func:`dense_points`)."""
    res = jnp.asarray(shape)
    xn = (points - aabb[0]) / (aabb[1] - aabb[0])
    inside = jnp.all((xn >= 0.0) & (xn <= 1.0), axis=-1)
    return inside, jnp.clip(jnp.round(xn * (res - 1)).astype(jnp.int32), 0, res - 1)


def dense_points(aabb, reso):
    """(X, Y, Z, 3) grid points spanning the box corners to corners."""
    axes = [jnp.linspace(aabb[0][i], aabb[1][i], int(reso[i])) for i in range(3)]
    return jnp.stack(jnp.meshgrid(*axes, indexing="ij"), -1)


@eqx.filter_jit
def density_at(field, x, t=None):
    """A field's density at points x (P, 3), at times t (P,) for a dynamic field (None: a static one);
    jitted at module level, so the grid updates of a run compile it once per field shape."""
    return field.density(x) if t is None else field.density(x, t)


def dilate(mask, radius: int = 1):
    """Binary dilation by a (2r+1)^3 cube (TensoRF max-pools its alpha volume with kernel 3)."""
    k = 2 * radius + 1
    out = jax.lax.reduce_window(mask.astype(jnp.float32), 0.0, jax.lax.max, (k, k, k), (1, 1, 1), "SAME")
    return out > 0.0


def occupied_bounds(grid: OccupancyGrid):
    """(2, 3) box of the occupied grid points (the whole box when nothing is occupied)."""
    pts = dense_points(grid.aabb, grid.mask.shape)
    m = grid.mask[..., None]
    lo = jnp.min(jnp.where(m, pts, jnp.inf), axis=(0, 1, 2))
    hi = jnp.max(jnp.where(m, pts, -jnp.inf), axis=(0, 1, 2))
    empty = ~jnp.any(grid.mask)
    return jnp.where(empty, grid.aabb, jnp.stack([lo, hi]))


class Compaction(eqx.Module):
    """Indices of up to ``budget`` selected entries of a flat boolean array."""

    index: jax.Array   # (budget,) int32 positions in the flat array
    valid: jax.Array   # (budget,) bool, False for padding
    count: jax.Array   # () number of selected entries before truncation
    overflow: jax.Array  # () selected entries that did not fit the budget


def compact(selected, budget: int) -> Compaction:
    """Gather the positions of True entries of a flat (M,) bool array into a static budget."""
    index = jnp.nonzero(selected, size=budget, fill_value=0)[0].astype(jnp.int32)
    count = jnp.sum(selected.astype(jnp.int32))
    valid = jnp.arange(budget) < count
    return Compaction(index, valid, count, jnp.maximum(count - budget, 0))


def evaluate_compacted(fn, c: Compaction, n: int, *inputs):
    """Evaluate ``fn`` on the compacted rows of flat inputs (M, ...) and scatter back to (n, ...) zeros.

    ``fn`` may return a pytree of arrays (e.g. density and features); each is scattered back.
    """
    gathered = [x[c.index] for x in inputs]

    def scatter(values):
        mask = c.valid.reshape((-1,) + (1,) * (values.ndim - 1))
        values = jnp.where(mask, values, 0.0)
        return jnp.zeros((n,) + values.shape[1:], values.dtype).at[c.index].add(values)

    return jax.tree_util.tree_map(scatter, fn(*gathered))
