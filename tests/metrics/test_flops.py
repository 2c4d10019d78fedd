"""XLA cost analysis against closed-form operation counts."""

import jax
import jax.numpy as jnp
import pytest

from frugal_jax.metrics import cost_of, flops_per_pixel
from frugal_jax.metrics.flops import _as_dict


def test_matmul_is_2mkn():
    m, k, n = 32, 48, 40
    a = jnp.ones((m, k), jnp.float32)
    b = jnp.ones((k, n), jnp.float32)
    cost = cost_of(lambda x, y: x @ y, a, b)
    assert cost["flops"] == 2 * m * k * n
    # reads both operands and writes the product, float32
    assert cost["bytes_accessed"] == 4 * (m * k + k * n + m * n)


def test_elementwise_counts_one_flop_per_op():
    x = jax.ShapeDtypeStruct((1000,), jnp.float32)
    cost = cost_of(lambda v: v * 2.0 + 1.0, x)
    assert cost["flops"] == 2 * 1000
    assert cost["bytes_accessed"] == 4 * 1000 * 2
    exp_cost = cost_of(jnp.exp, x)
    assert exp_cost["transcendentals"] == 1000


def test_flops_per_pixel_of_a_toy_renderer():
    n_rays, n_samples, width = 64, 16, 8
    w = jnp.ones((3, width), jnp.float32)

    def render(points, weights):  # (R, S, 3) -> (R, width): matmul, then sum over S
        return jnp.sum(points @ weights, axis=1)

    pts = jnp.ones((n_rays, n_samples, 3), jnp.float32)
    per_pixel = flops_per_pixel(render, pts, w, n_pixels=n_rays)
    matmul = 2 * n_samples * 3 * width
    assert matmul <= per_pixel <= matmul + n_samples * width
    with pytest.raises(ValueError):
        flops_per_pixel(render, pts, w, n_pixels=0)


def test_cost_analysis_list_and_dict_forms():
    assert _as_dict({"flops": 3}) == {"flops": 3.0}
    assert _as_dict([{"flops": 3.0, "bytes accessed": 1.0}, {"flops": 2.0}]) == {
        "flops": 5.0,
        "bytes accessed": 1.0,
    }
    with pytest.raises(RuntimeError):
        _as_dict(None)
