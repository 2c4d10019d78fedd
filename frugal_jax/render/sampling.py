"""Sample placement along rays: box intersection, fixed-step marching, stratified near/far."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def ray_aabb(origin, direction, aabb):
    """Entry and exit distances (t_in, t_out) of a ray and a box; t_in > t_out means a miss.

    Zero direction components are nudged to 1e-9 as TensoRF does, so no division by zero.
    The distances carry no gradient: samples move with the ray at fixed t, and the
    1/d^2 derivative of a nudged component would overflow.
    """
    origin, direction = jax.lax.stop_gradient(origin), jax.lax.stop_gradient(direction)
    d = jnp.where(jnp.abs(direction) < 1e-9, jnp.where(direction < 0, -1e-9, 1e-9), direction)
    ta = (aabb[0] - origin) / d
    tb = (aabb[1] - origin) / d
    return jnp.max(jnp.minimum(ta, tb)), jnp.min(jnp.maximum(ta, tb))


def march_box(origin, direction, aabb, near, far, n_samples: int, step: float, jitter):
    """TensoRF sampling: fixed steps from where the ray enters the box.

    Args:
        origin, direction: (3,) ray. aabb: (2, 3). near, far: distance bounds.
        n_samples: static count. step: distance between samples. jitter: () offset in [0, 1).

    Returns:
        t (N,) sample distances, deltas (N,) interval lengths (0 for samples outside
        the box or beyond far), valid (N,) bool.
    """
    t_in, t_out = ray_aabb(origin, direction, aabb)
    start = jnp.clip(t_in, near, far)
    t = start + step * (jnp.arange(n_samples, dtype=origin.dtype) + jitter)
    valid = (t < jnp.minimum(t_out, far)) & (t_in < t_out)
    return t, jnp.where(valid, step, 0.0), valid


def stratified(near, far, n_samples: int, u):
    """Stratified samples in [near, far]: one per bin, at fraction u (N,) inside each bin.

    Returns t (N,) and deltas (N,) (bin widths).
    """
    edges = jnp.linspace(near, far, n_samples + 1)
    t = edges[:-1] + (edges[1:] - edges[:-1]) * u
    return t, edges[1:] - edges[:-1]


def ray_jitter(key, n_rays: int, n_samples: int, randomize: bool, per_sample: bool):
    """Jitter fractions (B,) or (B, N): uniform when randomize, 0.5 (bin centres) otherwise."""
    shape = (n_rays, n_samples) if per_sample else (n_rays,)
    if not randomize:
        return jnp.full(shape, 0.5)
    return jax.random.uniform(key, shape)
