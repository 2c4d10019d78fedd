"""Safe numerics with finite values and gradients everywhere.

Every function here uses the *double where*: the unsafe branch of a
``jnp.where`` is fed a harmless value so that its gradient is finite too
(a plain ``where`` still back-propagates NaN from the branch it discards).
Keep numerical special cases here, in one place, as camp_zipnerf does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

TINY = 1e-20
MAX_EXP = 88.0  # exp(88) ~ 1.6e38 < float32 max


def safe_sqrt(x, eps: float = TINY):
    """sqrt(x) for x > eps, else 0; gradient 0 (not inf) at and below eps."""
    ok = x > eps
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def safe_log(x, eps: float = TINY):
    """log(max(x, eps)) with a finite gradient at x <= 0."""
    ok = x > eps
    return jnp.where(ok, jnp.log(jnp.where(ok, x, 1.0)), jnp.log(eps))


def safe_exp(x, max_value: float = MAX_EXP):
    """exp(min(x, max_value)): no overflow to inf in float32."""
    return jnp.exp(jnp.minimum(x, max_value))


def safe_div(num, den, eps: float = TINY):
    """num / den where |den| > eps, else 0, with finite gradients."""
    ok = jnp.abs(den) > eps
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def safe_norm(x, axis: int = -1, keepdims: bool = False, eps: float = TINY):
    """Euclidean norm with gradient 0 at the zero vector."""
    return safe_sqrt(jnp.sum(x * x, axis=axis, keepdims=keepdims), eps)


def safe_normalize(x, axis: int = -1, eps: float = TINY):
    """x / |x|, and 0 for the zero vector, with finite gradients."""
    n = safe_norm(x, axis=axis, keepdims=True, eps=eps)
    return safe_div(x, n, eps)


def log_lerp(t, v0, v1):
    """Log-linear interpolation exp((1-t) log v0 + t log v1) for v0, v1 > 0."""
    return jnp.exp((1.0 - t) * jnp.log(v0) + t * jnp.log(v1))


@jax.custom_jvp
def trunc_exp(x):
    """exp(x) whose gradient is taken at clip(x, -15, 15) (K-Planes' density activation).

    The value is :func:`safe_exp` (no float32 overflow); the derivative is bounded by
    exp(15), so a large pre-activation cannot blow up a step.
    """
    return safe_exp(x)


@trunc_exp.defjvp
def _trunc_exp_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return trunc_exp(x), jnp.exp(jnp.clip(x, -15.0, 15.0)) * dx
