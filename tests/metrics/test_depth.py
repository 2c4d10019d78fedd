"""Depth metrics against NumPy float64 oracles."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.metrics import abs_rel, delta1, depth_l1, depth_rmse, depth_valid, sq_rel


@pytest.fixture
def depths():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 4.0, (12, 15))
    pred = gt * rng.uniform(0.7, 1.4, gt.shape)
    gt[0, :5] = 0.0  # missing
    gt[1, 2] = np.inf
    gt[2, 3] = np.nan
    gt[3, 4] = -1.0
    mask = rng.random(gt.shape) > 0.3
    return pred.astype(np.float32), gt.astype(np.float32), mask


def _oracle_valid(gt, mask):
    return np.isfinite(gt) & (gt > 0) & mask


def test_depth_errors_match_numpy(depths):
    pred, gt, mask = depths
    for m in (None, mask):
        valid = _oracle_valid(gt, np.ones_like(mask) if m is None else m)
        p, g = pred[valid].astype(np.float64), gt[valid].astype(np.float64)
        assert float(depth_l1(pred, gt, m)) == pytest.approx(np.mean(np.abs(p - g)), rel=1e-5)
        assert float(depth_rmse(pred, gt, m)) == pytest.approx(np.sqrt(np.mean((p - g) ** 2)), rel=1e-5)
        assert float(abs_rel(pred, gt, m)) == pytest.approx(np.mean(np.abs(p - g) / g), rel=1e-5)
        assert float(sq_rel(pred, gt, m)) == pytest.approx(np.mean((p - g) ** 2 / g), rel=1e-5)
        ratio = np.maximum(p / g, g / p)
        assert float(delta1(pred, gt, m)) == pytest.approx(np.mean(ratio < 1.25), abs=1e-6)
        assert np.array_equal(np.asarray(depth_valid(gt, m)), valid)


def test_exact_prediction_is_zero_error(depths):
    _, gt, mask = depths
    pred = np.where(np.isfinite(gt), gt, 0.0)
    assert float(depth_l1(pred, gt, mask)) == 0.0
    assert float(depth_rmse(pred, gt)) == 0.0
    assert float(delta1(pred, gt)) == 1.0


def test_delta1_counts_bad_predictions_as_misses():
    gt = np.ones((2, 2), np.float32)
    pred = np.array([[1.0, 0.0], [-2.0, np.nan]], np.float32)
    assert float(delta1(pred, gt)) == pytest.approx(0.25)


def test_no_valid_pixels_gives_nan():
    gt = np.zeros((3, 3), np.float32)
    assert np.isnan(float(depth_l1(np.ones_like(gt), gt)))
    assert np.isnan(float(depth_rmse(np.ones_like(gt), gt)))


def test_gradients_finite_with_invalid_gt(depths):
    pred, gt, mask = depths
    for fn in (depth_l1, depth_rmse, abs_rel, sq_rel):
        g = jax.jit(jax.grad(lambda p: fn(p, jnp.asarray(gt), mask)))(jnp.asarray(pred))
        assert np.all(np.isfinite(np.asarray(g))), fn.__name__
