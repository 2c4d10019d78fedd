"""Transient / surface loss terms against direct NumPy formulas and closed forms."""

import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.losses.transient import (
    CoarseHDRTransient,
    HDRTransient,
    MonoDepth,
    MonoNormal,
    Reflectivity,
    SpaceCarving,
    Sparsity,
    WeightVariance,
    interval_variance,
    masked_mean,
    pool_bins,
    scale_shift_fit,
)

RNG = np.random.default_rng(0)


def test_hdr_transient_is_l1_of_log1p_on_active_rays():
    pred, gt = RNG.uniform(0, 2, (5, 7, 3)), RNG.uniform(0, 2, (5, 7, 3))
    active = np.array([True, False, True, True, False])
    ref = np.abs(np.log1p(pred) - np.log1p(gt))[active].mean()
    got = HDRTransient()({"transient": jnp.asarray(pred)}, {"transient": jnp.asarray(gt), "active": active}, None)
    assert float(got) == pytest.approx(ref, rel=1e-5)


def test_hdr_transient_without_active_rays_is_zero_and_finite():
    z = jnp.zeros((2, 4, 3))
    assert float(HDRTransient()({"transient": z}, {"transient": z, "active": jnp.zeros(2, bool)}, None)) == 0.0


def test_reflectivity_is_l1_of_integrated_transients():
    pred, gt = RNG.uniform(0, 1, (4, 6, 3)), RNG.uniform(0, 1, (4, 6, 3))
    ref = np.abs(pred.sum(1) - gt.sum(1)).mean()
    assert float(Reflectivity()({"transient": jnp.asarray(pred)}, {"transient": jnp.asarray(gt)}, None)) == \
        pytest.approx(ref, rel=1e-5)


def test_space_carving_sums_weight_in_empty_bins():
    hist, empty = RNG.uniform(0, 1, (3, 8)), RNG.uniform(size=(3, 8)) < 0.5
    ref = (hist * empty).sum(1).mean()
    assert float(SpaceCarving()({"weight_hist": jnp.asarray(hist)}, {"empty": jnp.asarray(empty, jnp.float32)},
                                None)) == pytest.approx(ref, rel=1e-5)


def test_interval_variance_matches_numerical_integration():
    """Piecewise-constant weights: sum_i w_i * mean over interval i of (s - c)^2, integrated finely."""
    t = np.sort(RNG.uniform(2, 6, (2, 9)), axis=1)
    deltas = RNG.uniform(0.05, 0.3, (2, 9))
    w = RNG.uniform(0, 1, (2, 9))
    c = np.array([3.5, 4.2])
    got = np.asarray(interval_variance(jnp.asarray(w), jnp.asarray(t), jnp.asarray(deltas), jnp.asarray(c)))
    u = (np.arange(20000) + 0.5) / 20000 - 0.5  # midpoints across each interval
    s = t[..., None] + u * deltas[..., None]
    ref = (w * ((s - c[:, None, None]) ** 2).mean(-1)).sum(-1)
    np.testing.assert_allclose(got, ref, rtol=1e-5)


def test_weight_variance_centres_on_the_argmax_sample():
    t = jnp.asarray([[1.0, 2.0, 3.0]])
    w = jnp.asarray([[0.2, 0.7, 0.1]])
    d = jnp.ones((1, 3))
    got = WeightVariance()({"patch": {"weights": w, "t": t, "deltas": d}}, {}, None)
    # interval i spans t_i -+ 1/2 about c = 2: mean (s - 2)^2 over [t-1/2-2, t+1/2-2] = x^2 + 1/12
    ref = 0.2 * (1 + 1 / 12) + 0.7 * (1 / 12) + 0.1 * (1 + 1 / 12)
    assert float(got) == pytest.approx(ref, rel=1e-6)


def test_sparsity_formula():
    sdf = RNG.normal(0, 0.02, 50)
    assert float(Sparsity(scale=100.0)({}, {"sparse_sdf": jnp.asarray(sdf)}, None)) == \
        pytest.approx(np.exp(-100 * np.abs(sdf)).mean(), rel=1e-5)


def test_scale_shift_fit_equals_polyfit_and_mono_depth_vanishes_on_affine_depth():
    target = RNG.uniform(1, 3, 40)
    mask = RNG.uniform(size=40) < 0.7
    pred = 2.5 * target - 0.75
    w, q = scale_shift_fit(jnp.asarray(pred), jnp.asarray(target), jnp.asarray(mask))
    ref_w, ref_q = np.polyfit(target[mask], pred[mask], 1)
    assert float(w) == pytest.approx(ref_w, rel=1e-4) and float(q) == pytest.approx(ref_q, abs=1e-4)
    loss = MonoDepth()({"depth": jnp.asarray(pred)}, {"mono_depth": jnp.asarray(target), "mono_mask": mask}, None)
    assert float(loss) < 1e-8


def test_mono_normal_zero_for_equal_and_known_for_orthogonal_normals():
    n = np.tile([[0.0, 0.0, 1.0]], (4, 1))
    m = np.tile([[1.0, 0.0, 0.0]], (4, 1))
    mask = np.ones(4, bool)
    term = MonoNormal()
    assert float(term({"normal": jnp.asarray(2 * n)}, {"mono_normal": jnp.asarray(n), "mono_mask": mask}, None)) \
        == pytest.approx(0.0, abs=1e-7)
    assert float(term({"normal": jnp.asarray(n)}, {"mono_normal": jnp.asarray(m), "mono_mask": mask}, None)) \
        == pytest.approx(2.0 + 1.0, rel=1e-6)


def test_masked_mean_broadcasts_the_mask():
    v = RNG.uniform(size=(3, 4))
    mask = np.array([True, False, True])
    assert float(masked_mean(jnp.asarray(v), jnp.asarray(mask))) == pytest.approx(v[mask].mean(), rel=1e-6)


def test_pool_bins_sums_groups_and_coarse_loss_uses_them():
    x = RNG.uniform(0, 1, (2, 10, 3))
    pooled = np.asarray(pool_bins(jnp.asarray(x), 4))
    ref = np.stack([x[:, 0:4].sum(1), x[:, 4:8].sum(1), x[:, 8:10].sum(1)], axis=1)  # the last group zero-padded
    np.testing.assert_allclose(pooled, ref, rtol=1e-6)
    y = RNG.uniform(0, 1, (2, 10, 3))
    active = np.array([True, True])
    got = CoarseHDRTransient(factor=4)({"transient": jnp.asarray(x)}, {"transient": jnp.asarray(y), "active": active},
                                       None)
    ref_loss = np.abs(np.log1p(ref) - np.log1p(np.asarray(pool_bins(jnp.asarray(y), 4)))).mean()
    assert float(got) == pytest.approx(ref_loss, rel=1e-5)
