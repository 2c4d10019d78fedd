"""The space a dynamic field's moving content occupies, as a voxel mask, and a field with it removed.

A static / dynamic split that makes each space-time plane constant in time
(:func:`.planes.time_reduced`) judges every point on its own. Content that moves through space
goes, but an object that turns or pulses in place keeps its core: those points are occupied at
every time, so their features barely vary. Removing the object needs a decision about the
object, not the point. :func:`moving_voxels` makes it on an occupancy grid over the field's box:

1. **seeds**: alpha = 1 - exp(-sigma * voxel size) at ``T`` times (:func:`alpha_over_time`); a
   voxel is a seed where it is occupied (alpha above ``appear``) at one time and free (below
   ``vanish``) at another. Content that is there at every time, even where a field fitted to a
   monocular camera that teleports between frames lets its density waver, is no seed. Seed
   components under ``min_size`` voxels (blinking specks) are dropped;
2. **growth**: the seeds grow by up to ``grow`` face-neighbour steps through voxels whose alpha
   range exceeds ``loose`` (the blurred rim of a moving surface is occupied part of the time,
   never fully free);
3. **closing** (``closing`` voxels) joins the pieces of one moving object;
4. **cores**: the holes of every axis-aligned slice of the mask are filled, so the
   always-occupied core of an object turning or pulsing in place goes with its moving shell;
5. a **dilation** (``dilation`` voxels) covers the blur of the surfaces.

Voxels that stay solid at every time (a still surface the moving content rests on) are added
only by the core filling, never by the growth, closing or dilation.

Still content next to the moving content is the least certain part of a field reduced in time:
a slab under a spinning box is seen only at the times the box leaves it, and the temporal median
of the planes there mixes in the box. :func:`time_away` picks, for each voxel within ``radius`` of
the mask, the sampled time at which the masked alpha around it is smallest: the time the moving
content is farthest away.

:class:`MaskedDensity` renders a field with zero density in the mask's voxels and, given the full
dynamic field and those times, evaluates the voxels around the mask at them. :class:`VoxelWeight`
renders how much of each ray's weight falls in the mask's voxels.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from ..render.compositing import density_alpha
from ..render.occupancy import OccupancyGrid, dense_points, nearest_grid_point

CUBE = ndimage.generate_binary_structure(3, 3)  # 26 neighbours


def alpha_over_time(field, resolution: int = 96, times: int = 16, chunk: int = 65536) -> np.ndarray:
    """(T, N, N, N) alpha of one grid spacing, 1 - exp(-sigma(x, t) * spacing), at the N^3 grid points
    spanning ``field.aabb`` corner to corner (:func:`frugal_jax.render.occupancy.dense_points`, the
    points an :class:`~frugal_jax.render.occupancy.OccupancyGrid` looks up) and ``times`` evenly
    spread times in [0, 1]."""
    aabb = jnp.asarray(field.aabb)
    step = float((aabb[1] - aabb[0]).max()) / (resolution - 1)
    pts = np.asarray(dense_points(aabb, (resolution,) * 3), np.float32).reshape(-1, 3)
    out = np.empty((times, len(pts)), np.float32)
    for k, t in enumerate(np.linspace(0.0, 1.0, times)):
        for i in range(0, len(pts), chunk):
            x = np.zeros((chunk, 3), np.float32)  # one compiled shape for every chunk
            n = len(pts[i:i + chunk])
            x[:n] = pts[i:i + chunk]
            out[k, i:i + n] = np.asarray(_alpha_at(field, jnp.asarray(x), jnp.float32(t), jnp.float32(step)))[:n]
    return out.reshape(times, resolution, resolution, resolution)


@eqx.filter_jit
def _alpha_at(field, x, t, step):
    """Alpha of one grid spacing ``step`` at points ``x`` (P, 3) and time ``t``: compiled once per field
    structure and chunk shape, so every call of :func:`alpha_over_time` on such a field reuses it."""
    return density_alpha(field.density(x, jnp.full(x.shape[0], t, x.dtype)), step)


def fill_slice_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` with the holes of every axis-aligned 2-D slice filled (union over the three axes)."""
    out = mask.copy()
    cross = ndimage.generate_binary_structure(2, 1)  # the background connects through a slice's 4-neighbours
    for axis in range(3):
        out |= ndimage.binary_fill_holes(mask, structure=np.expand_dims(cross, axis))
    return out


def moving_voxels(alpha, *, appear: float = 0.3, vanish: float = 0.05, min_size: int = 8, loose: float = 0.2,
                  grow: int = 6, closing: int = 4, dilation: int = 1, solid: float | None = 0.3) -> np.ndarray:
    """(N, N, N) bool mask of the moving content from alpha over time (T, N, N, N) (module docs).

    ``solid``: voxels whose alpha stays above it at every time are protected from the growth, the
    closing and the dilation (``None``: no such protection)."""
    alpha = np.asarray(alpha)
    if alpha.ndim != 4:
        raise ValueError(f"alpha over time must be (T, N, N, N), got shape {alpha.shape}")
    high, low = alpha.max(0), alpha.min(0)
    free = np.ones(low.shape, bool) if solid is None else low <= solid
    mask = drop_small_components((high > appear) & (low < vanish), min_size)
    if grow:
        through = ((high - low) > loose) & free
        mask = ndimage.binary_dilation(mask, iterations=grow, mask=through)  # 6 neighbours a step
    if closing:
        mask |= ndimage.binary_closing(mask, iterations=closing, border_value=0) & free
    mask = fill_slice_holes(mask)
    if dilation:
        mask |= ndimage.binary_dilation(mask, structure=CUBE, iterations=dilation) & free
    return mask


def time_away(alpha, mask, radius: int = 1) -> np.ndarray:
    """(N, N, N) float32: for each voxel outside ``mask`` and within ``radius`` voxels of it (26-neighbour
    steps), the time in [0, 1] of the ``T`` evenly spread samples of ``alpha`` (T, N, N, N) at which the
    largest masked alpha within ``radius`` voxels of it is smallest (the earliest such time); -1 elsewhere."""
    alpha, mask = np.asarray(alpha), np.asarray(mask, bool)
    if alpha.ndim != 4 or alpha.shape[1:] != mask.shape:
        raise ValueError(f"alpha (T, N, N, N) and mask (N, N, N) disagree: {alpha.shape} and {mask.shape}")
    if radius < 1:
        raise ValueError(f"radius must be at least 1 voxel, got {radius}")
    nearby = ndimage.maximum_filter(np.where(mask, alpha, 0.0), size=(1,) + (2 * radius + 1,) * 3, mode="constant")
    times = np.linspace(0.0, 1.0, alpha.shape[0])[nearby.argmin(0)]
    band = ndimage.binary_dilation(mask, structure=CUBE, iterations=radius) & ~mask
    return np.where(band, times, -1.0).astype(np.float32)


def drop_small_components(mask: np.ndarray, min_size: int) -> np.ndarray:
    """``mask`` without its 26-connected components of fewer than ``min_size`` voxels."""
    labels, n = ndimage.label(mask, structure=CUBE)
    sizes = ndimage.sum_labels(mask, labels, np.arange(1, n + 1))
    return np.isin(labels, 1 + np.flatnonzero(sizes >= min_size))


class MaskedDensity(eqx.Module):
    """``field`` with zero density where the grid ``removed`` is occupied (the voxels of
    :func:`moving_voxels` on the points of :func:`alpha_over_time`) and, where ``away`` (a grid of
    times over the same box, -1 off its band: :func:`time_away`) holds a time, the ``dynamic`` field at
    that time instead of ``field``.

    Renders like the field it wraps (density, colour and the shared-features path of
    :func:`frugal_jax.render.volume.render_rays`); times are passed through to ``field``. ``dynamic``
    must share ``field``'s decoder (a :class:`~frugal_jax.fields.planes.PlaneField` and its
    ``static_only`` part do), so that its features decode with ``field.rgb_from_features``.
    """

    field: eqx.Module
    removed: OccupancyGrid
    dynamic: eqx.Module | None = None
    away: jax.Array | None = None

    @classmethod
    def from_voxels(cls, field, voxels, dynamic=None, away=None) -> "MaskedDensity":
        """``field`` without the (N, N, N) bool ``voxels`` of a grid over ``field.aabb``; with ``dynamic`` and
        ``away`` (N, N, N) from :func:`time_away`, ``dynamic`` at those times around them."""
        if (dynamic is None) != (away is None):
            raise ValueError("pass both the dynamic field and its times away, or neither")
        if away is not None and np.shape(away) != np.shape(voxels):
            raise ValueError(f"times away {np.shape(away)} and removed voxels {np.shape(voxels)} disagree")
        return cls(field, OccupancyGrid(mask=jnp.asarray(voxels, bool), aabb=jnp.asarray(field.aabb)), dynamic,
                   None if away is None else jnp.asarray(away, jnp.float32))

    @property
    def aabb(self):
        return self.field.aabb

    def _voxel_values(self, x):
        """(P,) whether the points x (P, 3) are removed, and (P,) the time at which ``dynamic`` gives
        them (-1 where ``field`` does, always -1 without ``dynamic``): one grid lookup for both."""
        inside, idx = nearest_grid_point(x, self.aabb, self.removed.mask.shape)
        i, j, k = idx[..., 0], idx[..., 1], idx[..., 2]
        removed = inside & self.removed.mask[i, j, k]
        when = jnp.full(x.shape[:-1], -1.0) if self.away is None else jnp.where(inside, self.away[i, j, k], -1.0)
        return removed, when

    def density_and_features(self, x, t=None):
        removed, when = self._voxel_values(x)
        sigma, feat = self.field.density_and_features(x, t)
        if self.dynamic is not None:
            near = when >= 0.0
            sigma_near, feat_near = self.dynamic.density_and_features(x, jnp.where(near, when, 0.0).astype(x.dtype))
            sigma, feat = jnp.where(near, sigma_near, sigma), jnp.where(near[:, None], feat_near, feat)
        return jnp.where(removed, 0.0, sigma), feat

    def density(self, x, t=None):
        return self.density_and_features(x, t)[0]

    def rgb(self, x, d, t=None):
        return self.rgb_from_features(self.density_and_features(x, t)[1], d)

    def rgb_from_features(self, feat, d):
        return self.field.rgb_from_features(feat, d)


class VoxelWeight(eqx.Module):
    """``field``'s density with colour 1 inside the occupied voxels of ``voxels`` and 0 elsewhere: on a
    black background, the rendered colour of a ray is the compositing weight it puts inside them."""

    field: eqx.Module
    voxels: OccupancyGrid

    @property
    def aabb(self):
        return self.field.aabb

    def density_and_features(self, x, t=None):
        inside, idx = nearest_grid_point(x, self.voxels.aabb, self.voxels.mask.shape)
        hit = inside & self.voxels.mask[idx[..., 0], idx[..., 1], idx[..., 2]]
        return self.field.density(x, t), jnp.broadcast_to(hit.astype(x.dtype)[:, None], (x.shape[0], 3))

    def rgb_from_features(self, feat, d):
        return feat
