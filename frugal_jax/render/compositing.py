"""Emission-absorption volume compositing of one ray (vmap it over rays).

For samples i with density sigma_i over interval lengths delta_i:
``alpha_i = 1 - exp(-sigma_i delta_i)``, ``T_i = exp(-sum_{j<i} sigma_j delta_j)``,
``w_i = T_i alpha_i``. The exclusive sum is formed by shifting, not by
subtracting, so a huge density does not swamp earlier terms in float32.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..math import safe_div


def optical_depth(sigma, deltas):
    """sigma * delta per sample, negative densities and steps counting as 0."""
    return jnp.maximum(sigma, 0.0) * jnp.maximum(deltas, 0.0)


def density_alpha(sigma, deltas):
    """Opacity of each sample, 1 - exp(-sigma * delta) (accurate for small products)."""
    return -jnp.expm1(-optical_depth(sigma, deltas))


def alpha_weights(sigma, deltas):
    """Compositing weights (N,) and transmittance (N,) from densities (N,) and steps (N,)."""
    x = optical_depth(sigma, deltas)
    alpha = -jnp.expm1(-x)
    excl = jnp.concatenate([jnp.zeros_like(x[:1]), jnp.cumsum(x[:-1])])
    trans = jnp.exp(-excl)
    return alpha * trans, trans


def composite(weights, rgb, t, background=None):
    """Accumulate colour, depth and opacity along one ray.

    Args:
        weights: (N,) compositing weights. rgb: (N, 3) sample colours. t: (N,) sample distances.
        background: (3,) colour behind the ray, or None for black.

    Returns:
        dict with rgb (3,), depth () = expected distance of termination given that the ray
        terminates (0 for an empty ray), opacity () = sum of weights.
    """
    acc = jnp.sum(weights)
    color = jnp.sum(weights[:, None] * rgb, axis=0)
    if background is not None:
        color = color + (1.0 - acc) * jnp.asarray(background, dtype=color.dtype)
    depth = safe_div(jnp.sum(weights * t), acc, 1e-10)
    return {"rgb": color, "depth": depth, "opacity": acc}
