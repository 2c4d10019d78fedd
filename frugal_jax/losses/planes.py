"""Regularisers of plane fields (K-Planes, WavePlanes) as pytree terms.

Each term asks the field for what it acts on: ``feature_planes()`` (per scale, per plane,
channels-last (n_a, n_b, F); WavePlanes decodes its coefficients) and ``time_l1()``; the
space-time planes are those whose axis pair includes time (axis 1 of the plane is time).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..fields.planes import space_plane_ids, time_plane_ids
from .terms import as_weight


def plane_tv(plane):
    """K-Planes' ``compute_plane_tv`` of one (n_a, n_b, F) plane: 2 (mean sq. diff along a + along b)."""
    da = jnp.mean(jnp.square(plane[1:] - plane[:-1]))
    db = jnp.mean(jnp.square(plane[:, 1:] - plane[:, :-1]))
    return 2.0 * (da + db)


def second_difference_along(x, axis: int):
    """Second finite difference x[i+1] - 2 x[i] + x[i-1] along ``axis`` (the 1-D Laplacian)."""
    n = x.shape[axis]
    take = lambda a, b: jax.lax.slice_in_dim(x, a, b, axis=axis)
    return take(2, n) - 2.0 * take(1, n - 1) + take(0, n - 2)


def time_smoothness(plane, time_axis: int = 1):
    """SST (WavePlanes supplement Eq. 2): mean squared 1-D Laplacian along the time axis."""
    if plane.shape[time_axis] < 3:
        return jnp.zeros((), plane.dtype)
    return jnp.mean(jnp.square(second_difference_along(plane, time_axis)))


def total_plane_tv(field):
    """TV over every plane of every scale, the space planes counted twice (as the K-Planes code does)."""
    axes = field.axes
    total = 0.0
    for scale in field.feature_planes():
        total = total + sum(plane_tv(scale[i]) for i in space_plane_ids(axes))
        total = total + sum(plane_tv(p) for p in scale)
    return total


def total_time_smoothness(field):
    """SST summed over the space-time planes of every scale (0 for a static field)."""
    ids = time_plane_ids(field.axes)
    return sum((time_smoothness(s[i]) for s in field.feature_planes() for i in ids), jnp.zeros(()))


def directional_time_smoothness(field):
    """The directional variant: the time Laplacian on each wavelet detail band (cH, cV, cD) of the
    space-time planes, at every level, so temporal smoothness is asked of the coefficients
    themselves (WavePlanes' ``compute_plane_smoothness_wavelet``; bands are (F, h, w), time last)."""
    bands = field.time_detail_bands()
    return sum((time_smoothness(b, time_axis=-1) for b in bands), jnp.zeros(()))


class PlaneTV(eqx.Module):
    """Total variation of the feature planes (K-Planes' ``plane_tv``)."""

    weight: jax.Array = eqx.field(converter=as_weight)

    def __call__(self, out, batch, params, key=None):
        return total_plane_tv(params)


class TimeSmoothness(eqx.Module):
    """SST: smoothness along time of the space-time planes; ``directional`` acts on wavelet bands."""

    weight: jax.Array = eqx.field(converter=as_weight)
    directional: bool = eqx.field(static=True, default=False)

    def __call__(self, out, batch, params, key=None):
        if self.directional:
            return directional_time_smoothness(params)
        return total_time_smoothness(params)


class TimeL1(eqx.Module):
    """L1 on the space-time part: WavePlanes' coefficients |c|, K-Planes' |1 - plane|."""

    weight: jax.Array = eqx.field(converter=as_weight)

    def __call__(self, out, batch, params, key=None):
        return params.time_l1()
