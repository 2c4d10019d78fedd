"""The renderer on an analytic field: a hard sphere renders its closed-form depth and colour; budgets
truncate visibly (overflow counted) and skipping empty space changes nothing but the cost."""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.render.occupancy import OccupancyGrid, dense_points
from frugal_jax.render.volume import RenderSettings, render_rays


class Ball(eqx.Module):
    """Density `sigma` inside a sphere of radius r at the origin, a constant colour."""

    aabb: jax.Array
    radius: float = 0.5
    sigma: float = 1e4

    def density(self, x):
        return jnp.where(jnp.sum(x * x, -1) < self.radius ** 2, self.sigma, 0.0)

    def rgb(self, x, d):
        return jnp.broadcast_to(jnp.array([0.2, 0.4, 0.6]), x.shape)


AABB = jnp.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
SETTINGS = RenderSettings(n_samples=512, near=0.1, far=10.0, step=0.005, weight_threshold=1e-4,
                          background=(1.0, 1.0, 1.0))
render = eqx.filter_jit(render_rays)


def _rays(n=64, seed=0):
    rng = np.random.default_rng(seed)
    origins = np.tile([0.0, 0.0, -3.0], (n, 1))
    target = np.concatenate([rng.uniform(-0.8, 0.8, (n, 2)), np.zeros((n, 1))], -1)
    d = target - origins
    return jnp.asarray(origins, jnp.float32), jnp.asarray(d / np.linalg.norm(d, axis=-1, keepdims=True), jnp.float32)


def _sphere_hit(o, d, r):
    b = np.sum(o * d, -1)
    disc = b * b - (np.sum(o * o, -1) - r * r)
    return np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.nan)


def test_hard_sphere_depth_and_colour_match_closed_form():
    o, d = _rays()
    out = render(Ball(AABB), None, o, d, jax.random.PRNGKey(0), SETTINGS, False)
    t_hit = _sphere_hit(np.asarray(o, np.float64), np.asarray(d, np.float64), 0.5)
    hit = np.isfinite(t_hit)
    assert hit.any() and (~hit).any()
    np.testing.assert_allclose(np.asarray(out["depth"])[hit], t_hit[hit], atol=SETTINGS.step)
    np.testing.assert_allclose(np.asarray(out["opacity"])[hit], 1.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(out["rgb"])[hit], np.tile([0.2, 0.4, 0.6], (hit.sum(), 1)), atol=1e-5)
    np.testing.assert_allclose(np.asarray(out["rgb"])[~hit], 1.0, atol=1e-6)  # background


def test_occupancy_skipping_is_lossless_and_cheaper():
    o, d = _rays(seed=1)
    field = Ball(AABB)
    pts = dense_points(AABB, (33, 33, 33))
    mask = jnp.sum(pts * pts, -1) < 0.6 ** 2  # conservative grid around the ball
    grid = OccupancyGrid(mask=mask, aabb=AABB)
    full = render(field, None, o, d, jax.random.PRNGKey(0), SETTINGS, False)
    skip = render(field, grid, o, d, jax.random.PRNGKey(0), SETTINGS, False)
    np.testing.assert_allclose(np.asarray(skip["rgb"]), np.asarray(full["rgb"]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(skip["depth"]), np.asarray(full["depth"]), atol=1e-6)
    assert int(skip["density_evals"]) < 0.5 * int(full["density_evals"])


def test_budget_overflow_is_counted_not_hidden():
    o, d = _rays(seed=2)
    field = Ball(AABB)
    full = render(field, None, o, d, jax.random.PRNGKey(0), SETTINGS, False)
    occupied = int(full["occupied"])
    tight = dataclasses.replace(SETTINGS, density_budget=occupied / o.shape[0] / 2)
    out = render(field, None, o, d, jax.random.PRNGKey(0), tight, False)
    assert int(out["density_overflow"]) == occupied - math.ceil(o.shape[0] * tight.density_budget)
    assert int(full["density_overflow"]) == 0 and int(full["color_overflow"]) == 0


def test_rays_missing_the_box_and_degenerate_directions_are_finite():
    o = jnp.array([[5.0, 5.0, 5.0], [0.0, 0.0, -3.0], [0.0, 0.0, -3.0]])
    d = jnp.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])  # away, axis-aligned, zero
    field = Ball(AABB)

    def loss(o, d):
        out = render_rays(field, None, o, d, jax.random.PRNGKey(0), SETTINGS, True)
        return jnp.sum(out["rgb"]) + jnp.sum(out["depth"])

    value, grads = jax.value_and_grad(loss, argnums=(0, 1))(o, d)
    assert np.isfinite(float(value))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
    out = render(field, None, o, d, jax.random.PRNGKey(0), SETTINGS, False)
    np.testing.assert_allclose(np.asarray(out["rgb"])[0], 1.0)  # missed: background
    assert float(out["depth"][1]) == pytest.approx(2.5, abs=SETTINGS.step)


def test_stratified_ndc_sampling_covers_near_to_far():
    s = RenderSettings(n_samples=64, near=0.0, far=1.0, sampling="stratified", background=None)
    o = jnp.array([[0.0, 0.0, -1.0]])
    d = jnp.array([[0.0, 0.0, 2.0]])  # NDC ray from z=-1 to z=+1
    field = Ball(jnp.array([[-1.5, -1.67, -1.0], [1.5, 1.67, 1.0]]), radius=0.25)
    out = render(field, None, o, d, jax.random.PRNGKey(0), s, False)
    # hits z = -0.25 at t' = 0.375; the bin width limits the accuracy
    assert float(out["depth"][0]) == pytest.approx(0.375, abs=1.0 / 64)


def test_chunked_image_render_counts_only_real_rays():
    from frugal_jax.render.images import render_image_rays

    o, d = _rays(n=50, seed=3)
    field = Ball(AABB)
    direct = render(field, None, o, d, jax.random.PRNGKey(0), SETTINGS, False)
    tight = dataclasses.replace(SETTINGS, density_budget=4.0, color_budget=2.0)  # forces the overflow retry
    chunked = render_image_rays(field, None, np.asarray(o), np.asarray(d), tight, chunk=16)  # 50 = 3 x 16 + 2
    np.testing.assert_allclose(chunked["rgb"], np.asarray(direct["rgb"]), atol=1e-6)
    assert chunked["density_evals"] == int(np.asarray(direct["ray_density_samples"]).sum()) == int(direct["occupied"])
    assert chunked["color_evals"] == int(direct["color_evals"])
