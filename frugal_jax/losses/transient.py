"""Loss terms of surface reconstruction from lidar transients (Transientangelo) and its baselines.

Every term follows :mod:`frugal_jax.losses.terms`: ``term(out, batch, params, key) -> scalar``.
The keys they read:

* ``out["transient"]`` (B, T, C) rendered transient, divided by the measurement scale (so
  measured peaks are ~1); ``batch["transient"]`` the measured one on the same scale;
  ``batch["active"]`` (B,) rays with any measured signal; ``batch["empty"]`` (B, T) bins where
  the measurement is empty; ``out["weight_hist"]`` (B, T) weights binned at path length 2r.
* ``out["patch"]``: renders of unseen-pose patches, ``weights``/``t``/``deltas`` (P, N) (RegNeRF's
  depth smoothness is :class:`frugal_jax.losses.DepthSmoothness` on ``out["patch_depth"]``).
* ``batch["sparse_sdf"]`` SDF at random points of the box; ``out["gradients"]`` SDF gradients.
* ``batch["mono_depth"]``, ``batch["mono_normal"]``, ``batch["mono_mask"]`` MonoSDF priors.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..fields.sdf import eikonal_loss
from ..math import safe_div, safe_normalize
from .terms import as_weight

_W = lambda v: eqx.field(default_factory=lambda: as_weight(v), converter=as_weight)  # noqa: E731


def masked_mean(values, mask):
    """Mean of ``values`` over the entries where ``mask`` (broadcast over trailing axes) is true; 0 if none."""
    mask = jnp.broadcast_to(mask.reshape(mask.shape + (1,) * (values.ndim - mask.ndim)), values.shape)
    mask = mask.astype(values.dtype)
    return safe_div(jnp.sum(values * mask), jnp.sum(mask))


def hdr_transient_l1(pred, gt, active):
    """L1 of log(1 + x) between transients (B, T, C), averaged over the active rays' bins."""
    return masked_mean(jnp.abs(jnp.log1p(jnp.maximum(pred, 0.0)) - jnp.log1p(gt)), active)


def interval_variance(weights, t, deltas, centre):
    """Sum over samples of ``w_i * mean_{s in interval i} (s - centre)^2`` (B,): the exact variance of
    piecewise-constant weights about ``centre`` (B,). Interval i spans t_i -+ delta_i / 2, and
    ``mean (s - c)^2 = (a^2 + a b + b^2) / 3`` with a, b its ends relative to c."""
    a = t - 0.5 * deltas - centre[:, None]
    b = t + 0.5 * deltas - centre[:, None]
    return jnp.sum(weights * (a * a + a * b + b * b) / 3.0, axis=-1)


def scale_shift_fit(pred, target, mask):
    """Least-squares (w, q) with ``w * target + q ~ pred`` on the masked entries (MonoSDF's alignment),
    from centred sums (no cancellation); w = 0 when the masked target is constant."""
    m = mask.astype(pred.dtype)
    n = jnp.sum(m)
    mean_t, mean_p = safe_div(jnp.sum(m * target), n), safe_div(jnp.sum(m * pred), n)
    dt, dp = m * (target - mean_t), m * (pred - mean_p)
    w = safe_div(jnp.sum(dt * dp), jnp.sum(dt * dt), 1e-12)
    return w, mean_p - w * mean_t


class HDRTransient(eqx.Module):
    """Transientangelo / TransientNeRF's transient loss, L1(log(1 + pred), log(1 + gt)) on active rays."""

    weight: jax.Array = _W(1.0)

    def __call__(self, out, batch, params, key=None):
        return hdr_transient_l1(out["transient"], batch["transient"], batch["active"])


def pool_bins(transient, factor: int):
    """Sum (B, T, C) transients over groups of ``factor`` consecutive bins (zero-padded at the end)."""
    B, T, C = transient.shape
    pad = (-T) % factor
    x = jnp.pad(transient, ((0, 0), (0, pad), (0, 0)))
    return x.reshape(B, (T + pad) // factor, factor, C).sum(axis=2)


class CoarseHDRTransient(eqx.Module):
    """The HDR transient loss on bins pooled ``factor`` at a time: a wider basin of attraction in depth
    for surfaces that start far from the measured one (not in the paper; see methods/surface.py)."""

    weight: jax.Array = _W(1.0)
    factor: int = eqx.field(default=16, static=True)

    def __call__(self, out, batch, params, key=None):
        return hdr_transient_l1(pool_bins(out["transient"], self.factor), pool_bins(batch["transient"], self.factor),
                                batch["active"])


class Reflectivity(eqx.Module):
    """L1 between time-integrated rendered and measured transients (the integrated intensity)."""

    weight: jax.Array = _W(3e-3)

    def __call__(self, out, batch, params, key=None):
        return jnp.mean(jnp.abs(jnp.sum(out["transient"], axis=-2) - jnp.sum(batch["transient"], axis=-2)))


class SpaceCarving(eqx.Module):
    """Rendering weight that lands in bins where the measurement is empty, summed per ray, mean over rays."""

    weight: jax.Array = _W(7e-3)

    def __call__(self, out, batch, params, key=None):
        return jnp.mean(jnp.sum(out["weight_hist"] * batch["empty"], axis=-1))


class WeightVariance(eqx.Module):
    """Variance of the weights of unseen-pose patch rays about their argmax depth (exact interval form)."""

    weight: jax.Array = _W(1e-3)

    def __call__(self, out, batch, params, key=None):
        p = out["patch"]
        best = jnp.argmax(p["weights"], axis=-1)
        centre = jax.lax.stop_gradient(jnp.take_along_axis(p["t"], best[:, None], axis=-1)[:, 0])
        return jnp.mean(interval_variance(p["weights"], p["t"], p["deltas"], centre))


class Sparsity(eqx.Module):
    """mean(exp(-a |sdf|)) at random points of the box: discourages surfaces where nothing is seen."""

    weight: jax.Array = _W(3e-7)
    scale: float = 100.0

    def __call__(self, out, batch, params, key=None):
        return jnp.mean(jnp.exp(-self.scale * jnp.abs(batch["sparse_sdf"])))


class Eikonal(eqx.Module):
    """mean((|grad sdf| - 1)^2) over the ray samples."""

    weight: jax.Array = _W(1e-5)

    def __call__(self, out, batch, params, key=None):
        return eikonal_loss(out["gradients"].reshape(-1, 3))


class ImageL1(eqx.Module):
    """L1 between the rendered and the target (integrated, gamma-corrected) colours."""

    weight: jax.Array = _W(1.0)

    def __call__(self, out, batch, params, key=None):
        return jnp.mean(jnp.abs(out["rgb"] - batch["rgb"]))


class MonoDepth(eqx.Module):
    """MonoSDF's scale- and shift-invariant depth loss on the masked rays (the rendered expected depth)."""

    weight: jax.Array = _W(0.1)

    def __call__(self, out, batch, params, key=None):
        mask = batch["mono_mask"]
        depth = out["depth"]
        w, q = jax.lax.stop_gradient(scale_shift_fit(depth, batch["mono_depth"], mask))
        return masked_mean(jnp.square(w * batch["mono_depth"] + q - depth), mask)


class MonoNormal(eqx.Module):
    """MonoSDF's normal loss: L1 plus (1 - cos) between rendered and prior unit normals, masked."""

    weight: jax.Array = _W(0.05)

    def __call__(self, out, batch, params, key=None):
        n = safe_normalize(out["normal"])
        prior = batch["mono_normal"]
        per_ray = jnp.sum(jnp.abs(n - prior), axis=-1) + (1.0 - jnp.sum(n * prior, axis=-1))
        return masked_mean(per_ray, batch["mono_mask"])
