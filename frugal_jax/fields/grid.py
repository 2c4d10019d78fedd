"""Interpolation on dense feature grids: bilinear planes, linear lines.

Grids use ``align_corners=True`` semantics: normalised coordinate -1 is the centre
of the first cell and +1 the centre of the last, as TensoRF's ``grid_sample``.
Planes are stored channels-last, (A, B, R); lines (L, R).

A grid that grows during a run is stored *padded*: its arrays have the final (capacity) shape
and only a leading corner of ``size`` points per axis is in use. The lookups take that size as
an optional traced argument and the resampling below keeps the capacity shape, so growing the
grid changes values, never shapes, and a jitted training step is compiled once.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp


def _index_and_weight(coord, size):
    """Lower corner index (int32) and fractional weight for a normalised coordinate in [-1, 1] on an
    axis of ``size`` points (a Python int, or a traced int32 scalar)."""
    x = (jnp.clip(coord, -1.0, 1.0) + 1.0) * 0.5 * (size - 1)
    i0 = jnp.clip(jnp.floor(x), 0, jnp.maximum(size - 2, 0)).astype(jnp.int32)
    w = x - i0
    return i0, w


def sample_plane(plane, ab, size=None):
    """Bilinear lookup of a (A, B, R) plane at points ab (P, 2) in [-1, 1] -> (P, R).

    ``size`` (2,): the points in use per axis of a padded plane (default: all of them). (Reading the
    four corners with one gather compiled faster but ran 1.5 to 4 times slower here.)
    """
    A, B = (plane.shape[0], plane.shape[1]) if size is None else (size[0], size[1])
    ia, wa = _index_and_weight(ab[:, 0], A)
    ib, wb = _index_and_weight(ab[:, 1], B)
    ia1 = jnp.minimum(ia + 1, A - 1)
    ib1 = jnp.minimum(ib + 1, B - 1)
    wa, wb = wa[:, None], wb[:, None]
    return ((1 - wa) * ((1 - wb) * plane[ia, ib] + wb * plane[ia, ib1])
            + wa * ((1 - wb) * plane[ia1, ib] + wb * plane[ia1, ib1]))


def sample_line(line, c, size=None):
    """Linear lookup of a (L, R) line at coordinates c (P,) in [-1, 1] -> (P, R); ``size``: the points in
    use of a padded line (default: all)."""
    L = line.shape[0] if size is None else size
    i, w = _index_and_weight(c, L)
    i1 = jnp.minimum(i + 1, L - 1)
    return (1 - w)[:, None] * line[i] + w[:, None] * line[i1]


def _aligned_coords(capacity: int, n):
    """Normalised coordinates of the first ``n`` of ``capacity`` points of an axis with ``n`` points in
    use, corners aligned (``linspace(-1, 1, n)``; the rest continue past +1 and are masked)."""
    return jnp.arange(capacity, dtype=jnp.float32) * (2.0 / jnp.maximum(n - 1, 1).astype(jnp.float32)) - 1.0


@partial(jax.jit, static_argnames=("shape",))
def resample_plane(plane, src, dst, shape=None):
    """The ``src`` (2,) corner of a padded (A, B, R) plane, resampled bilinearly to ``dst`` (2,) points
    per axis (corners aligned) in a padded plane of ``shape`` (A', B') (default: the same), zero
    outside the new corner. ``src`` and ``dst`` are traced: one program for every size."""
    A, B = plane.shape[:2] if shape is None else shape
    a, b = jnp.meshgrid(_aligned_coords(A, dst[0]), _aligned_coords(B, dst[1]), indexing="ij")
    out = sample_plane(plane, jnp.stack([a.ravel(), b.ravel()], -1), size=src).reshape(A, B, plane.shape[-1])
    inside = (jnp.arange(A) < dst[0])[:, None] & (jnp.arange(B) < dst[1])[None, :]
    return jnp.where(inside[..., None], out, 0.0)


@partial(jax.jit, static_argnames=("length",))
def resample_line(line, src, dst, length=None):
    """The first ``src`` points of a padded (L, R) line resampled linearly to ``dst`` points (corners
    aligned) in a padded line of ``length`` (default: L), zero after them."""
    L = line.shape[0] if length is None else length
    out = sample_line(line, _aligned_coords(L, dst), size=src)
    return jnp.where((jnp.arange(L) < dst)[:, None], out, 0.0)


def resize_plane(plane, size_a: int, size_b: int):
    """Bilinearly resample a (A, B, R) plane to (size_a, size_b, R), corners aligned."""
    return resample_plane(plane, jnp.array(plane.shape[:2]), jnp.array((size_a, size_b)), shape=(size_a, size_b))


def resize_line(line, size: int):
    """Linearly resample a (L, R) line to (size, R), corners aligned."""
    return resample_line(line, jnp.int32(line.shape[0]), jnp.int32(size), length=size)


def padded(array, shape):
    """``array`` in the leading corner of a zero array of ``shape`` (same rank, no smaller)."""
    if tuple(array.shape) == tuple(shape):
        return array
    if any(a > b for a, b in zip(array.shape, shape)):
        raise ValueError(f"an array of shape {tuple(array.shape)} does not fit in {tuple(shape)}")
    return jnp.pad(array, [(0, b - a) for a, b in zip(array.shape, shape)])


def positional_encoding(x, n_freqs: int):
    """TensoRF/NeRF frequency encoding without the identity: (P, D) -> (P, 2 D n_freqs).

    Layout [sin(2^0 x), ..., sin(2^{F-1} x), cos(...)] with each frequency block over D.
    """
    if n_freqs == 0:
        return x[:, :0]
    freqs = 2.0 ** jnp.arange(n_freqs, dtype=x.dtype)
    scaled = (x[:, :, None] * freqs).reshape(x.shape[0], -1)
    return jnp.concatenate([jnp.sin(scaled), jnp.cos(scaled)], axis=-1)
