"""Compositing against a float64 NumPy oracle, and finite values/gradients on hard cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.render.compositing import alpha_weights, composite, density_alpha


def oracle(sigma, deltas, rgb, t, bg):
    """Float64 reference: explicit product form of the transmittance."""
    sigma, deltas, rgb, t = (np.asarray(a, np.float64) for a in (sigma, deltas, rgb, t))
    alpha = 1.0 - np.exp(-sigma * deltas)
    trans = np.array([np.prod(1.0 - alpha[:i]) for i in range(len(alpha))])
    w = trans * alpha
    acc = w.sum()
    color = (w[:, None] * rgb).sum(0) + (1 - acc) * np.asarray(bg)
    depth = (w * t).sum() / acc if acc > 1e-10 else 0.0
    return w, color, depth, acc


def test_matches_float64_oracle():
    rng = np.random.default_rng(0)
    for _ in range(10):
        n = 64
        sigma = rng.exponential(2.0, n) * (rng.random(n) < 0.4)
        deltas = rng.uniform(0.01, 0.1, n)
        rgb, t = rng.random((n, 3)), np.cumsum(deltas)
        w, _ = alpha_weights(jnp.asarray(sigma, jnp.float32), jnp.asarray(deltas, jnp.float32))
        out = composite(w, jnp.asarray(rgb, jnp.float32), jnp.asarray(t, jnp.float32), (1.0, 1.0, 1.0))
        w64, c64, d64, a64 = oracle(sigma, deltas, rgb, t, (1, 1, 1))
        np.testing.assert_allclose(np.asarray(w), w64, atol=1e-6)
        np.testing.assert_allclose(np.asarray(out["rgb"]), c64, atol=1e-5)
        np.testing.assert_allclose(float(out["depth"]), d64, rtol=1e-5)
        np.testing.assert_allclose(float(out["opacity"]), a64, atol=1e-6)


def test_density_alpha_against_float64_oracle():
    sigma = np.array([1e-9, 1e-3, 0.5, 20.0, 1e8, -3.0, 2.0])
    deltas = np.array([1e-3, 0.01, 0.1, 0.1, 1.0, 0.1, -0.5])  # negative density or step: no opacity
    expected = -np.expm1(-np.maximum(sigma, 0) * np.maximum(deltas, 0))
    got = np.asarray(density_alpha(jnp.asarray(sigma, jnp.float32), jnp.asarray(deltas, jnp.float32)))
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=0)
    w, t = alpha_weights(jnp.asarray(sigma, jnp.float32), jnp.asarray(deltas, jnp.float32))
    np.testing.assert_allclose(np.asarray(w), got * np.asarray(t), rtol=1e-6)


def test_huge_density_after_small_one_keeps_earlier_transmittance():
    """sigma 1e8 after a small term: the shifted exclusive sum keeps T exact (a subtracted one would not)."""
    sigma = jnp.array([1.0, 1e8, 1.0])
    deltas = jnp.array([0.1, 0.1, 0.1])
    w, trans = alpha_weights(sigma, deltas)
    np.testing.assert_allclose(np.asarray(trans), [1.0, np.exp(-0.1), 0.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(w), [1 - np.exp(-0.1), np.exp(-0.1), 0.0], rtol=1e-6)


def _loss(sigma, deltas, rgb, t):
    w, _ = alpha_weights(sigma, deltas)
    out = composite(w, rgb, t, (1.0, 1.0, 1.0))
    return jnp.sum(out["rgb"]) + out["depth"] + out["opacity"]


@pytest.mark.parametrize("case", ["sigma_1e8", "zero_steps", "empty_ray", "missed_box", "huge_and_zero_steps"])
def test_hard_cases_finite_values_and_gradients(case):
    n = 16
    sigma = jnp.full((n,), 0.5)
    deltas = jnp.full((n,), 0.05)
    if case == "sigma_1e8":
        sigma = jnp.full((n,), 1e8)
    elif case == "zero_steps":
        deltas = jnp.zeros((n,))
    elif case == "empty_ray":
        sigma = jnp.zeros((n,))
    elif case == "missed_box":  # the renderer gives every sample delta 0 and sigma 0
        sigma, deltas = jnp.zeros((n,)), jnp.zeros((n,))
    elif case == "huge_and_zero_steps":
        sigma, deltas = jnp.full((n,), 1e8), jnp.zeros((n,)).at[3].set(1e-7)
    rgb = jnp.full((n, 3), 0.3)
    t = jnp.linspace(2.0, 6.0, n)
    value = _loss(sigma, deltas, rgb, t)
    grads = jax.grad(_loss, argnums=(0, 1, 2, 3))(sigma, deltas, rgb, t)
    assert np.isfinite(float(value))
    for g in grads:
        assert np.all(np.isfinite(np.asarray(g)))
    w, _ = alpha_weights(sigma, deltas)
    out = composite(w, rgb, t, (1.0, 1.0, 1.0))
    if case in ("empty_ray", "missed_box", "zero_steps"):
        np.testing.assert_allclose(np.asarray(out["rgb"]), 1.0, atol=1e-6)  # pure background
        assert float(out["depth"]) == 0.0
    if case == "sigma_1e8":
        assert float(out["depth"]) == pytest.approx(2.0)
        np.testing.assert_allclose(np.asarray(out["rgb"]), 0.3, atol=1e-6)
