"""Few-shot regularisers against direct formulas (float64 NumPy oracles) and on hard cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.losses.fewshot import (
    DepthSmoothness, Distortion, Occlusion, PearsonDepth, SampleDensityL1, SparseDepth,
    black_white_mask, density_l1_samples, depth_smoothness, distortion, distortion_quadratic,
    edges_from_deltas, edges_from_samples, normalize_edges, occlusion_penalty, pearson_depth_loss,
    sparse_depth_loss)
from frugal_jax.losses.terms import evaluate

# jit the pure functions: one compile per shape instead of dozens of eager op dispatches
distortion, distortion_quadratic, normalize_edges = map(jax.jit, (distortion, distortion_quadratic, normalize_edges))
edges_from_samples, edges_from_deltas, depth_smoothness = map(jax.jit, (edges_from_samples, edges_from_deltas, depth_smoothness))
pearson_depth_loss, sparse_depth_loss, black_white_mask = map(jax.jit, (pearson_depth_loss, sparse_depth_loss, black_white_mask))
occlusion_penalty = jax.jit(occlusion_penalty, static_argnums=(1, 3))


def _finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(tree))


def np_distortion(w, e):
    """The definition as a double loop, float64."""
    w, e = np.asarray(w, np.float64), np.asarray(e, np.float64)
    m = 0.5 * (e[1:] + e[:-1])
    total = 0.0
    for i in range(len(w)):
        for j in range(len(w)):
            total += w[i] * w[j] * abs(m[i] - m[j])
    for i in range(len(w)):
        total += w[i] ** 2 * (e[i + 1] - e[i]) / 3.0
    return total


def _random_ray(rng, n):
    w = rng.random(n)
    w = w / w.sum() * rng.uniform(0.3, 1.0)
    e = np.sort(rng.uniform(0.0, 5.0, n + 1))
    return w, e


# ------------------------------------------------------------------ distortion


@pytest.mark.parametrize("n", [1, 2, 7, 32])
def test_distortion_linear_equals_double_loop(n):
    rng = np.random.default_rng(n)
    for _ in range(3):
        w, e = _random_ray(rng, n)
        ref = np_distortion(w, e)
        assert float(distortion(jnp.asarray(w, jnp.float32), jnp.asarray(e, jnp.float32))) == pytest.approx(ref, abs=1e-5, rel=1e-5)
        assert float(distortion_quadratic(jnp.asarray(w, jnp.float32), jnp.asarray(e, jnp.float32))) == pytest.approx(ref, abs=1e-5, rel=1e-5)


def test_distortion_gradient_matches_quadratic_form_and_finite_differences():
    rng = np.random.default_rng(3)
    w, e = _random_ray(rng, 12)
    wj, ej = jnp.asarray(w, jnp.float32), jnp.asarray(e, jnp.float32)
    gw, ge = jax.grad(distortion, argnums=(0, 1))(wj, ej)
    qw, qe = jax.grad(distortion_quadratic, argnums=(0, 1))(wj, ej)
    np.testing.assert_allclose(gw, qw, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(ge, qe, atol=1e-5, rtol=1e-5)
    # central differences of the float64 oracle
    h = 1e-6
    fd_w = np.array([(np_distortion(w + h * np.eye(12)[i], e) - np_distortion(w - h * np.eye(12)[i], e)) / (2 * h)
                     for i in range(12)])
    fd_e = np.array([(np_distortion(w, e + h * np.eye(13)[i]) - np_distortion(w, e - h * np.eye(13)[i])) / (2 * h)
                     for i in range(13)])
    np.testing.assert_allclose(gw, fd_w, atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(ge, fd_e, atol=1e-4, rtol=1e-4)


def test_distortion_zero_weights_and_zero_length_ray_are_finite():
    e = jnp.linspace(0.0, 1.0, 9)
    w = jnp.zeros(8)
    assert float(distortion(w, e)) == 0.0
    assert _finite(jax.grad(distortion, argnums=(0, 1))(w, e))
    flat = jnp.full(9, 2.0)
    assert float(distortion(jnp.ones(8) / 8, normalize_edges(flat))) == 0.0
    assert _finite(jax.grad(lambda e: distortion(jnp.ones(8) / 8, normalize_edges(e)))(flat))


def test_edges_from_samples_and_deltas():
    t = jnp.array([1.0, 1.5, 2.5, 3.0])
    np.testing.assert_allclose(edges_from_samples(t), [0.75, 1.25, 2.0, 2.75, 3.25])
    # uniform step: both helpers give [t - step/2, t + step/2]
    tu = 0.3 + 0.1 * jnp.arange(6)
    np.testing.assert_allclose(edges_from_samples(tu), 0.25 + 0.1 * np.arange(7), atol=1e-6)
    np.testing.assert_allclose(edges_from_deltas(tu, jnp.full(6, 0.1)), 0.25 + 0.1 * np.arange(7), atol=1e-6)
    # samples outside the box (delta 0) give zero-length intervals at the end
    d = jnp.array([0.1, 0.1, 0.1, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(edges_from_deltas(tu, d), [0.25, 0.35, 0.45, 0.55, 0.55, 0.55, 0.55], atol=1e-6)
    np.testing.assert_allclose(normalize_edges(jnp.array([1.0, 2.0, 5.0])), [0.0, 0.25, 1.0])


def test_distortion_term_averages_rays_on_midpoint_edges():
    rng = np.random.default_rng(5)
    B, N = 4, 10
    t = np.sort(rng.uniform(0.5, 4.0, (B, N)), axis=1)
    w = rng.random((B, N)) / N
    out = {"t": jnp.asarray(t, jnp.float32), "weights": jnp.asarray(w, jnp.float32)}
    ref = np.mean([np_distortion(w[b], np.asarray(edges_from_samples(jnp.asarray(t[b])), np.float64)) for b in range(B)])
    assert float(Distortion(weight=0.01)(out, {}, None)) == pytest.approx(ref, rel=1e-5)
    refn = np.mean([np_distortion(w[b], np.asarray(normalize_edges(edges_from_samples(jnp.asarray(t[b]))))) for b in range(B)])
    assert float(Distortion(normalize=True)(out, {}, None)) == pytest.approx(refn, rel=1e-5)


# ------------------------------------------------------------------ occlusion


def test_occlusion_penalises_exactly_the_first_samples():
    rng = np.random.default_rng(0)
    sigma = rng.uniform(0.0, 5.0, (3, 16))
    got = float(occlusion_penalty(jnp.asarray(sigma, jnp.float32), 4))
    ref = sigma[:, :4].sum() / sigma.size  # FreeNeRF: mean over all B*N entries of sigma * mask
    assert got == pytest.approx(ref, rel=1e-6)
    # changing a sample beyond reg_range does not change the loss
    bumped = sigma.copy()
    bumped[:, 4:] += 100.0
    assert float(occlusion_penalty(jnp.asarray(bumped, jnp.float32), 4)) == pytest.approx(got, rel=1e-6)
    g = np.asarray(jax.grad(lambda s: occlusion_penalty(s, 4))(jnp.asarray(sigma, jnp.float32)))
    np.testing.assert_allclose(g[:, :4], 1.0 / sigma.size)
    assert np.all(g[:, 4:] == 0)
    assert float(occlusion_penalty(jnp.asarray(sigma), 0)) == 0.0


def test_occlusion_black_white_prior():
    rgb = jnp.array([[1.0, 1.0, 1.0], [0.0, 0.005, 0.0], [0.5, 0.2, 0.9], [0.995, 0.99, 1.0]])
    wb = black_white_mask(rgb)
    np.testing.assert_array_equal(wb, [True, True, False, True])
    rng = np.random.default_rng(1)
    sigma = rng.uniform(0.0, 2.0, (4, 12))
    mask = np.zeros((4, 12), bool)
    mask[:, :3] = True
    mask[[0, 1, 3], :6] = True
    ref = (sigma * mask).sum() / sigma.size
    got = occlusion_penalty(jnp.asarray(sigma, jnp.float32), 3, wb, wb_range=6)
    assert float(got) == pytest.approx(ref, rel=1e-6)
    out = {"sigma": jnp.asarray(sigma, jnp.float32)}
    term = Occlusion(weight=0.1, reg_range=3, wb_prior=True, wb_range=6)
    assert float(term(out, {"rgb": rgb}, None)) == pytest.approx(ref, rel=1e-6)
    assert float(Occlusion(reg_range=3)(out, {}, None)) == pytest.approx(sigma[:, :3].sum() / sigma.size, rel=1e-6)


def test_occlusion_refuses_output_without_sigma():
    with pytest.raises(KeyError, match="Occlusion needs 'sigma'"):
        Occlusion()({"weights": jnp.zeros((2, 4))}, {}, None)


# ------------------------------------------------------------------ depth smoothness


def test_depth_smoothness_against_loops():
    rng = np.random.default_rng(2)
    d = rng.uniform(1.0, 3.0, (3, 5, 5))
    P, S, _ = d.shape
    total = 0.0
    for p in range(P):
        for i in range(S - 1):
            for j in range(S - 1):
                total += (d[p, i, j] - d[p, i, j + 1]) ** 2 + (d[p, i, j] - d[p, i + 1, j]) ** 2
    ref = total / (P * (S - 1) ** 2)
    assert float(depth_smoothness(jnp.asarray(d, jnp.float32))) == pytest.approx(ref, rel=1e-5)
    term = DepthSmoothness(weight=0.1, patch_size=5)
    assert float(term({"depth": jnp.asarray(d.reshape(-1), jnp.float32)}, {}, None)) == pytest.approx(ref, rel=1e-5)
    assert float(depth_smoothness(jnp.full((2, 4, 4), 7.0))) == 0.0
    with pytest.raises(ValueError, match="5x5 patches"):
        term({"depth": jnp.zeros(30)}, {}, None)


# ------------------------------------------------------------------ Pearson


def test_pearson_equals_one_minus_corrcoef_and_is_affine_invariant():
    rng = np.random.default_rng(4)
    mono = rng.uniform(0.5, 4.0, 64)
    pred = 2.0 / mono + 0.3 * rng.standard_normal(64)
    ref = 1.0 - np.corrcoef(pred, mono)[0, 1]
    got = float(pearson_depth_loss(jnp.asarray(pred, jnp.float32), jnp.asarray(mono, jnp.float32)))
    assert got == pytest.approx(ref, abs=1e-5)
    for scale, shift in [(0.01, 3.0), (7.0, -2.0), (1e3, 10.0)]:
        moved = float(pearson_depth_loss(jnp.asarray(pred, jnp.float32), jnp.asarray(scale * mono + shift, jnp.float32)))
        assert moved == pytest.approx(got, abs=1e-4)
    assert float(pearson_depth_loss(jnp.asarray(mono), jnp.asarray(3 * mono + 1))) == pytest.approx(0.0, abs=1e-5)
    assert float(pearson_depth_loss(jnp.asarray(mono), jnp.asarray(-mono))) == pytest.approx(2.0, abs=1e-5)


def test_pearson_term_per_patch_and_constant_depth_is_finite():
    rng = np.random.default_rng(6)
    pred, mono = rng.random(32), rng.random(32)
    out, batch = {"depth": jnp.asarray(pred, jnp.float32)}, {"mono_depth": jnp.asarray(mono, jnp.float32)}
    per_patch = np.mean([1 - np.corrcoef(pred[k:k + 16], mono[k:k + 16])[0, 1] for k in (0, 16)])
    assert float(PearsonDepth(patch_size=4)(out, batch, None)) == pytest.approx(per_patch, abs=1e-5)
    assert float(PearsonDepth()(out, batch, None)) == pytest.approx(1 - np.corrcoef(pred, mono)[0, 1], abs=1e-5)
    const = jnp.full(16, 2.0)
    loss, g = jax.value_and_grad(pearson_depth_loss, argnums=(0, 1))(const, jnp.asarray(mono[:16], jnp.float32))
    assert float(loss) == 1.0 and _finite(g)
    loss, g = jax.value_and_grad(pearson_depth_loss, argnums=(0, 1))(const, const)
    assert float(loss) == 1.0 and _finite(g)


# ------------------------------------------------------------------ sparse depth, sample L1


def test_sparse_depth_is_disparity_l1_on_the_mask():
    pred = np.array([1.0, 2.0, 4.0, 0.5])
    target = np.array([2.0, 2.0, 1.0, 0.0])
    mask = np.array([True, True, True, False])
    ref = np.mean(np.abs(1 / pred[:3] - 1 / target[:3]))
    assert float(sparse_depth_loss(jnp.asarray(pred), jnp.asarray(target), jnp.asarray(mask))) == pytest.approx(ref)
    term = SparseDepth(weight=0.1)
    assert float(term({"depth": jnp.asarray(pred)}, {"sparse_depth": jnp.asarray(target)}, None)) == pytest.approx(ref)
    # empty mask and zero rendered depth: finite values and gradients
    f = lambda p: sparse_depth_loss(p, jnp.asarray(target), jnp.zeros(4, bool))  # noqa: E731
    assert float(f(jnp.asarray(pred))) == 0.0 and _finite(jax.grad(f)(jnp.asarray(pred)))
    g = jax.grad(lambda p: sparse_depth_loss(p, jnp.asarray(target), jnp.asarray(mask)))(jnp.zeros(4))
    assert _finite(g)


def test_sample_density_l1_and_objective_wiring():
    sigma = jnp.array([[0.0, -1.0, 2.0], [3.0, 0.0, 0.0]])
    assert float(density_l1_samples(sigma)) == pytest.approx(1.0)
    rng = np.random.default_rng(7)
    B, N = 16, 8
    out = {"t": jnp.asarray(np.sort(rng.uniform(1, 3, (B, N)), 1), jnp.float32),
           "weights": jnp.asarray(rng.random((B, N)) / N, jnp.float32),
           "sigma": jnp.asarray(rng.random((B, N)), jnp.float32),
           "depth": jnp.asarray(rng.uniform(1, 3, B), jnp.float32)}
    batch = {"rgb": jnp.asarray(rng.random((B, 3)), jnp.float32), "mono_depth": jnp.asarray(rng.random(B), jnp.float32),
             "sparse_depth": jnp.asarray(rng.uniform(1, 3, B), jnp.float32)}
    terms = {"dist": Distortion(0.01), "occ": Occlusion(0.01, reg_range=3, wb_prior=True), "smooth": DepthSmoothness(0.1, patch_size=4),
             "mono": PearsonDepth(0.1), "sparse": SparseDepth(0.1), "l1": SampleDensityL1(1e-3)}

    def total(out):
        return evaluate(terms, out, batch, None)[0]

    value, grads = jax.jit(jax.value_and_grad(total))(out)
    assert np.isfinite(float(value)) and _finite(grads)
