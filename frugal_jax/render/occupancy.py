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
    """Boolean voxel grid over a box. ``mask`` (X, Y, Z) bool; ``aabb`` (2, 3); grid points on the box corners.

    ``shape`` (3,) int32, if given: only the leading ``shape`` corner of ``mask`` is the grid (the rest
    is False), so a grid of another resolution has the same array shapes (a padded grid, as the
    fields of :mod:`frugal_jax.fields.tensorf`). ``outside`` () bool, if given: what points outside
    the box count as (default: empty); a grid of everything with ``outside`` True skips nothing, as
    no grid at all, but has the pytree of the masks that replace it.
    """

    mask: jax.Array
    aabb: jax.Array
    shape: jax.Array | None = None
    outside: jax.Array | None = None

    @property
    def points(self):
        """(3,) grid points per axis (traced for a padded grid)."""
        return self.mask.shape if self.shape is None else self.shape

    def __call__(self, points):
        """Occupied flags (...,) for world points (..., 3); outside the box is empty."""
        inside, idx = nearest_grid_point(points, self.aabb, self.points)
        occupied = inside & self.mask[idx[..., 0], idx[..., 1], idx[..., 2]]
        return occupied if self.outside is None else occupied | (~inside & self.outside)

    @property
    def fraction(self):
        """Occupied fraction of the voxels."""
        if self.shape is None:
            return jnp.mean(self.mask.astype(jnp.float32))
        return jnp.sum(self.mask) / jnp.prod(self.shape).astype(jnp.float32)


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


def padded_points(aabb, reso, capacity):
    """(X, Y, Z, 3) points of a padded grid of ``capacity`` (static) whose leading ``reso`` (3,) corner
    spans the box corner to corner (traced ``reso``: the same program for every resolution); points
    past the corner continue the spacing, and ``in_use`` (X, Y, Z) marks the grid's own."""
    axes, used = [], []
    for i in range(3):
        k = jnp.arange(int(capacity[i]), dtype=jnp.float32)
        n = reso[i]
        axes.append(aabb[0][i] + (aabb[1][i] - aabb[0][i]) * k / jnp.maximum(n - 1, 1).astype(jnp.float32))
        used.append(k < n)
    in_use = used[0][:, None, None] & used[1][None, :, None] & used[2][None, None, :]
    return jnp.stack(jnp.meshgrid(*axes, indexing="ij"), -1), in_use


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
    if grid.shape is None:
        pts = dense_points(grid.aabb, grid.mask.shape)
    else:
        pts, _ = padded_points(grid.aabb, grid.shape, grid.mask.shape)
    m = grid.mask[..., None]
    lo = jnp.min(jnp.where(m, pts, jnp.inf), axis=(0, 1, 2))
    hi = jnp.max(jnp.where(m, pts, -jnp.inf), axis=(0, 1, 2))
    empty = ~jnp.any(grid.mask)
    return jnp.where(empty, grid.aabb, jnp.stack([lo, hi]))


class Compaction(eqx.Module):
    """Indices of up to ``budget`` selected entries of a flat boolean array (``index`` None: the budget
    holds every entry, so they are evaluated in place, without a gather and a scatter)."""

    index: jax.Array | None  # (budget,) int32 positions in the flat array
    valid: jax.Array   # (budget,) bool, False for padding (in place: the selection itself)
    count: jax.Array   # () number of selected entries before truncation
    overflow: jax.Array  # () selected entries that did not fit the budget


def compact(selected, budget: int) -> Compaction:
    """Gather the positions of True entries of a flat (M,) bool array into a static budget."""
    count = jnp.sum(selected.astype(jnp.int32))
    if budget >= selected.shape[0]:
        return Compaction(None, selected, count, jnp.zeros((), jnp.int32))
    index = jnp.nonzero(selected, size=budget, fill_value=0)[0].astype(jnp.int32)
    valid = jnp.arange(budget) < count
    return Compaction(index, valid, count, jnp.maximum(count - budget, 0))


def evaluate_compacted(fn, c: Compaction, n: int, *inputs):
    """Evaluate ``fn`` on the compacted rows of flat inputs (M, ...) and scatter back to (n, ...) zeros.

    ``fn`` may return a pytree of arrays (e.g. density and features); each is scattered back.
    """
    if c.index is None:  # every entry fits: evaluate them all where they are, zero where not selected
        def unselected_zero(values):
            return jnp.where(c.valid.reshape((-1,) + (1,) * (values.ndim - 1)), values, 0.0)
        return jax.tree_util.tree_map(unselected_zero, fn(*inputs))
    gathered = [x[c.index] for x in inputs]

    def scatter(values):
        mask = c.valid.reshape((-1,) + (1,) * (values.ndim - 1))
        values = jnp.where(mask, values, 0.0)
        return jnp.zeros((n,) + values.shape[1:], values.dtype).at[c.index].add(values)

    return jax.tree_util.tree_map(scatter, fn(*gathered))

