"""Depth error metrics over valid pixels.

A pixel is valid where the ground truth is positive and finite (missing
depth is stored as 0, inf or NaN) and, if given, where ``mask`` is true.
Every metric averages over valid pixels only and is NaN when there are none.
Invalid pixels are fed harmless values before any division (the double
where), so gradients with respect to ``pred`` stay finite.

Shapes: ``pred`` and ``gt`` are ``(..., H, W)`` (any shape works: the mean
runs over all axes, giving a scalar), ``mask`` broadcasts to them.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

__all__ = ["abs_rel", "delta1", "depth_l1", "depth_rmse", "depth_valid", "sq_rel"]


def depth_valid(gt: ArrayLike, mask: ArrayLike | None = None) -> Bool[Array, "..."]:
    """Valid-pixel mask: ``gt > 0``, ``gt`` finite, and ``mask`` if given.

    Args:
        gt: ground-truth depth, any shape.
        mask: optional boolean (or 0/1) mask broadcastable to ``gt``.

    Returns:
        Boolean array with the shape of ``gt``.
    """
    gt = jnp.asarray(gt)
    valid = jnp.isfinite(gt) & (gt > 0)
    if mask is not None:
        valid = valid & jnp.broadcast_to(jnp.asarray(mask).astype(bool), gt.shape)
    return valid


def _valid_mean(values: Array, valid: Array) -> Float[Array, ""]:
    """Mean of ``values`` over ``valid``; NaN if nothing is valid."""
    count = jnp.sum(valid)
    total = jnp.sum(jnp.where(valid, values, 0.0))
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.nan)


def _prepare(pred, gt, mask):
    pred, gt = jnp.asarray(pred), jnp.asarray(gt)
    dtype = jnp.result_type(float, pred.dtype, gt.dtype)
    pred, gt = pred.astype(dtype), gt.astype(dtype)
    valid = depth_valid(gt, mask)
    gt_safe = jnp.where(valid, gt, 1.0)
    pred_safe = jnp.where(valid, pred, 1.0)
    return pred_safe, gt_safe, valid


def depth_l1(pred: ArrayLike, gt: ArrayLike, mask: ArrayLike | None = None) -> Float[Array, ""]:
    """Mean absolute depth error ``mean |pred - gt|`` over valid pixels.

    Args:
        pred: predicted depth, any shape.
        gt: ground-truth depth, same shape.
        mask: optional mask broadcastable to ``gt``.

    Returns:
        Scalar error in depth units.
    """
    p, g, valid = _prepare(pred, gt, mask)
    return _valid_mean(jnp.abs(p - g), valid)


def depth_rmse(pred: ArrayLike, gt: ArrayLike, mask: ArrayLike | None = None) -> Float[Array, ""]:
    """Root mean squared depth error ``sqrt(mean (pred - gt)^2)`` over valid pixels.

    Args/Returns: as :func:`depth_l1`.
    """
    p, g, valid = _prepare(pred, gt, mask)
    return jnp.sqrt(_valid_mean((p - g) ** 2, valid))


def abs_rel(pred: ArrayLike, gt: ArrayLike, mask: ArrayLike | None = None) -> Float[Array, ""]:
    """Mean absolute relative error ``mean |pred - gt| / gt`` over valid pixels.

    Args/Returns: as :func:`depth_l1` (dimensionless).
    """
    p, g, valid = _prepare(pred, gt, mask)
    return _valid_mean(jnp.abs(p - g) / g, valid)


def sq_rel(pred: ArrayLike, gt: ArrayLike, mask: ArrayLike | None = None) -> Float[Array, ""]:
    """Mean squared relative error ``mean (pred - gt)^2 / gt`` over valid pixels.

    Args/Returns: as :func:`depth_l1` (in depth units).
    """
    p, g, valid = _prepare(pred, gt, mask)
    return _valid_mean((p - g) ** 2 / g, valid)


def delta1(
    pred: ArrayLike,
    gt: ArrayLike,
    mask: ArrayLike | None = None,
    threshold: float = 1.25,
) -> Float[Array, ""]:
    """Fraction of valid pixels with ``max(pred / gt, gt / pred) < threshold``.

    A non-positive or non-finite prediction on a valid pixel counts as a miss.

    Args:
        pred, gt, mask: as :func:`depth_l1`.
        threshold: ratio bound (1.25 for delta_1; 1.25**2, 1.25**3 for the others).

    Returns:
        Scalar in [0, 1].
    """
    p, g, valid = _prepare(pred, gt, mask)
    ok = (p > 0) & jnp.isfinite(p)
    p_safe = jnp.where(ok, p, 1.0)
    ratio = jnp.maximum(p_safe / g, g / p_safe)
    hit = ok & (ratio < threshold)
    return _valid_mean(hit.astype(p.dtype), valid)
