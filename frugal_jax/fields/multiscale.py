"""FrugalNeRF's multi-scale shared voxels: coarser views of one TensoRF VM field.

FrugalNeRF keeps a single set of VM planes and lines and reads coarser scales out of
them (factors 4 and 16 by default). A coarse scale is therefore not a separate set of
parameters: :func:`scale_view` builds it *inside the traced computation* from the
full-resolution arrays, so a loss on any scale sends its gradient back to the shared
storage and one optimiser step moves every scale at once. The basis matrix, the
shading MLP and all static settings are shared leaves (the very same arrays).

Two downsampling strategies:

``"nearest"`` (the paper's choice)
    Strided slicing: planes ``p[::f, ::f]``, lines ``l[::f]``. On an axis with ``n``
    fine grid points the view keeps the points ``0, f, ..., m f`` with
    ``m = floor((n - 1) / f)``, i.e. ``m + 1`` points. The box's minimum corner stays
    and its maximum corner moves to the last kept point,
    ``aabb_min + (aabb_max - aabb_min) * m f / (n - 1)``, so that every coarse grid
    point is exactly a fine grid point in world space (align-corners grids). Points
    beyond the moved corner clamp to the coarse grid's border, as everywhere else.

``"bilinear"``
    Corner-aligned bilinear (planes) / linear (lines) resampling of the fine arrays to
    ``ceil(n / f)`` points per axis with :func:`frugal_jax.fields.grid.resample_plane`
    and :func:`~frugal_jax.fields.grid.resample_line`: coarse point ``k`` of ``n_c`` sits
    at fine index ``k (n - 1) / (n_c - 1)`` and takes the bilinear interpolation of its
    (up to four) fine neighbours, like ``torch.nn.functional.interpolate(...,
    mode="bilinear", align_corners=True)``. This is point resampling, not an area
    average over the ``f x f`` footprint. The box is unchanged (the corners coincide),
    and the coarse voxel is ``(n - 1) / (n_c - 1) ~ f`` fine voxels wide.

Both modes need at least two coarse points per axis, i.e. ``n - 1 >= f`` on every
axis; :func:`scale_view` raises ``ValueError`` otherwise (when the resolution is known, i.e.
outside a traced function). A padded field (see :mod:`frugal_jax.fields.tensorf`) gives a
padded view: the counts above apply to the points in use, which may change inside a compiled
step without new shapes.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .grid import resample_line, resample_plane
from .tensorf import LINE_AXES, PLANE_AXES, TensoRFVM

MODES = ("nearest", "bilinear")


def _check_factor(factor) -> int:
    if isinstance(factor, bool) or int(factor) != factor or int(factor) < 1:
        raise ValueError(f"scale factor must be a positive integer, not {factor!r}")
    return int(factor)


def _vm_leaves(field: TensoRFVM):
    return (field.density_planes, field.density_lines, field.app_planes, field.app_lines)


def scale_view(field: TensoRFVM, factor: int, mode: str = "nearest") -> TensoRFVM:
    """The same field on a grid ``factor`` times coarser, computed from ``field``'s arrays.

    Args:
        field: the full-resolution (shared) VM field.
        factor: integer downsampling factor; 1 returns ``field`` itself.
        mode: ``"nearest"`` (strided slicing, box max corner moved to the last kept
            grid point) or ``"bilinear"`` (corner-aligned resampling to
            ``ceil(n / factor)`` points, box unchanged); see the module docstring.

    Returns:
        A :class:`TensoRFVM` whose planes and lines are functions of ``field``'s (so
        gradients reach them) and whose basis, MLP and static settings are the same.

    Raises:
        ValueError: unknown mode, a factor that is not a positive integer, or a factor
            leaving fewer than two grid points on some axis (needs ``n - 1 >= factor``).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
    f = _check_factor(factor)
    if f == 1:
        return field
    if not isinstance(field.reso, jax.core.Tracer):
        reso = np.asarray(field.resolution, dtype=np.int64)
        too_small = [ax for ax in range(3) if reso[ax] - 1 < f]
        if too_small:
            raise ValueError(
                f"scale factor {f} leaves fewer than 2 grid points on axis {too_small[0]} "
                f"(resolution {reso.tolist()}; each axis needs at least factor + 1 = {f + 1} points)")
    reso = field.reso

    if mode == "nearest":
        def planes(ps):
            return tuple(p[::f, ::f] for p in ps)

        def lines(ls):
            return tuple(l[::f] for l in ls)

        kept = (reso - 1) // f  # coarse intervals per axis; the last kept fine point is kept * f
        coarse = kept + 1
        ratio = (kept * f).astype(field.aabb.dtype) / (reso - 1).astype(field.aabb.dtype)
        lo, hi = field.aabb[0], field.aabb[1]
        aabb = jnp.stack([lo, lo + (hi - lo) * ratio])
    else:
        coarse = (reso + f - 1) // f
        cap = [math.ceil(int(n) / f) for n in field.capacity]

        def planes(ps):
            return tuple(resample_plane(p, reso[jnp.array(ab)], coarse[jnp.array(ab)], shape=(cap[ab[0]], cap[ab[1]]))
                         for p, ab in zip(ps, PLANE_AXES))

        def lines(ls):
            return tuple(resample_line(l, reso[c], coarse[c], length=cap[c]) for l, c in zip(ls, LINE_AXES))

        aabb = field.aabb

    dp, dl, ap, al = _vm_leaves(field)
    return eqx.tree_at(lambda g: (g.density_planes, g.density_lines, g.app_planes, g.app_lines, g.aabb, g.reso),
                       field, (planes(dp), lines(dl), planes(ap), lines(al), aabb, coarse.astype(jnp.int32)))


def scale_step(step: float, factor: int) -> float:
    """Ray-marching step for a scale: the fine step times ``factor``.

    The coarse voxel is ``factor`` times wider than the fine one, so keeping the same
    number of samples per voxel means a ``factor`` times longer step (and ``factor``
    times fewer samples per ray on the coarse scale).
    """
    f = _check_factor(factor)
    return float(step) * f


def multiscale_fields(field: TensoRFVM, factors=(1, 4, 16), mode: str = "nearest") -> tuple[TensoRFVM, ...]:
    """``scale_view(field, f, mode)`` for each factor, in order (factor 1 is ``field``)."""
    return tuple(scale_view(field, f, mode) for f in factors)
