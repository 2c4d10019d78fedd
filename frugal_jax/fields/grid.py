"""Interpolation on dense feature grids: bilinear planes, linear lines.

Grids use ``align_corners=True`` semantics: normalised coordinate -1 is the centre
of the first cell and +1 the centre of the last, as TensoRF's ``grid_sample``.
Planes are stored channels-last, (A, B, R); lines (L, R).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp


def _index_and_weight(coord, size):
    """Lower corner index (int32) and fractional weight for a normalised coordinate in [-1, 1]."""
    x = (jnp.clip(coord, -1.0, 1.0) + 1.0) * 0.5 * (size - 1)
    i0 = jnp.clip(jnp.floor(x), 0, max(size - 2, 0)).astype(jnp.int32)
    w = x - i0
    return i0, w


def sample_plane(plane, ab):
    """Bilinear lookup of a (A, B, R) plane at points ab (P, 2) in [-1, 1] -> (P, R)."""
    A, B = plane.shape[0], plane.shape[1]
    ia, wa = _index_and_weight(ab[:, 0], A)
    ib, wb = _index_and_weight(ab[:, 1], B)
    ia1 = jnp.minimum(ia + 1, A - 1)
    ib1 = jnp.minimum(ib + 1, B - 1)
    wa, wb = wa[:, None], wb[:, None]
    return ((1 - wa) * ((1 - wb) * plane[ia, ib] + wb * plane[ia, ib1])
            + wa * ((1 - wb) * plane[ia1, ib] + wb * plane[ia1, ib1]))


def sample_line(line, c):
    """Linear lookup of a (L, R) line at coordinates c (P,) in [-1, 1] -> (P, R)."""
    L = line.shape[0]
    i, w = _index_and_weight(c, L)
    i1 = jnp.minimum(i + 1, L - 1)
    return (1 - w)[:, None] * line[i] + w[:, None] * line[i1]


# jitted: called eagerly (grid upsampling, a coarse scale's render) it is one compiled program per shape
# instead of some twenty op-by-op ones; inside a jitted step it is inlined as before
@partial(jax.jit, static_argnames=("size_a", "size_b"))
def resize_plane(plane, size_a: int, size_b: int):
    """Bilinearly resample a (A, B, R) plane to (size_a, size_b, R), corners aligned."""
    a, b = jnp.meshgrid(jnp.linspace(-1, 1, size_a), jnp.linspace(-1, 1, size_b), indexing="ij")
    out = sample_plane(plane, jnp.stack([a.ravel(), b.ravel()], -1))
    return out.reshape(size_a, size_b, plane.shape[-1])


@partial(jax.jit, static_argnames=("size",))
def resize_line(line, size: int):
    """Linearly resample a (L, R) line to (size, R), corners aligned."""
    return sample_line(line, jnp.linspace(-1, 1, size))


def positional_encoding(x, n_freqs: int):
    """TensoRF/NeRF frequency encoding without the identity: (P, D) -> (P, 2 D n_freqs).

    Layout [sin(2^0 x), ..., sin(2^{F-1} x), cos(...)] with each frequency block over D.
    """
    if n_freqs == 0:
        return x[:, :0]
    freqs = 2.0 ** jnp.arange(n_freqs, dtype=x.dtype)
    scaled = (x[:, :, None] * freqs).reshape(x.shape[0], -1)
    return jnp.concatenate([jnp.sin(scaled), jnp.cos(scaled)], axis=-1)
