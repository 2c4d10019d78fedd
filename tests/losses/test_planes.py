"""Plane regularisers against NumPy formulas; SST acts along the time axis only."""

import jax
import jax.numpy as jnp
import numpy as np

from frugal_jax.fields.planes import DYNAMIC_AXES, LinearDecoder, PlaneField
from frugal_jax.fields.waveplanes import WavePlanes
from frugal_jax.losses.planes import (PlaneTV, TimeL1, TimeSmoothness, plane_tv, time_smoothness,
                                      total_plane_tv, total_time_smoothness)

BOX = np.array([[-1.0] * 3, [1.0] * 3])


def test_plane_tv_matches_the_kplanes_formula():
    p = np.random.default_rng(0).normal(size=(5, 7, 3))
    ref = 2 * (np.mean((p[1:] - p[:-1]) ** 2) + np.mean((p[:, 1:] - p[:, :-1]) ** 2))
    np.testing.assert_allclose(plane_tv(jnp.asarray(p)), ref, rtol=1e-5)


def test_time_smoothness_is_the_second_difference_along_time():
    t = np.arange(9.0)
    quad = np.broadcast_to((0.5 * t ** 2)[None, :, None], (4, 9, 2))
    np.testing.assert_allclose(time_smoothness(jnp.asarray(quad)), 1.0, rtol=1e-6)  # d2 of t^2/2 is 1
    lin = np.broadcast_to(t[None, :, None], (4, 9, 2))
    assert float(time_smoothness(jnp.asarray(lin))) == 0.0
    along_space = np.broadcast_to((0.5 * np.arange(4.0) ** 2)[:, None, None], (4, 9, 2))
    assert float(time_smoothness(jnp.asarray(along_space))) == 0.0  # variation in space is not penalised


def _field(seed=0):
    rng = np.random.default_rng(seed)
    planes = []
    for a, b in DYNAMIC_AXES:
        planes.append(jnp.asarray(rng.normal(1.0, 0.2, (4, 6 if b == 3 else 4, 2)), jnp.float32))
    dec = LinearDecoder(2, width=4, hidden_layers=1, key=jax.random.PRNGKey(0))
    return PlaneField((tuple(planes),), dec, jnp.asarray(BOX, jnp.float32), DYNAMIC_AXES, "hp")


def test_terms_sum_over_the_right_planes():
    f = _field()
    P = [np.asarray(p) for p in f.planes[0]]
    tv = sum(plane_tv(jnp.asarray(P[i])) for i in (0, 1, 3)) + sum(plane_tv(jnp.asarray(p)) for p in P)
    np.testing.assert_allclose(PlaneTV(weight=1.0)(None, None, f), tv, rtol=1e-5)
    np.testing.assert_allclose(total_plane_tv(f), tv, rtol=1e-5)
    sst = sum(np.mean((P[i][:, 2:] - 2 * P[i][:, 1:-1] + P[i][:, :-2]) ** 2) for i in (2, 4, 5))
    np.testing.assert_allclose(TimeSmoothness(weight=1.0)(None, None, f), sst, rtol=1e-5)
    np.testing.assert_allclose(total_time_smoothness(f), sst, rtol=1e-5)
    l1 = sum(np.mean(np.abs(1 - P[i])) for i in (2, 4, 5))
    np.testing.assert_allclose(TimeL1(weight=1.0)(None, None, f), l1, rtol=1e-5)


def test_waveplanes_l1_and_directional_sst_act_on_coefficients():
    w = WavePlanes(BOX, (8, 8, 8, 8), key=jax.random.PRNGKey(0), n_features=2, levels=2, wavelet="haar",
                   decoder_width=4, decoder_layers=1)
    w = jax.tree_util.tree_map(lambda x: x + 0.1, w)
    stored = [c for i in (2, 4, 5) for c in jax.tree_util.tree_leaves(w.coeffs[i])]
    np.testing.assert_allclose(TimeL1(weight=1.0)(None, None, w), sum(np.mean(np.abs(np.asarray(c))) for c in stored),
                               rtol=1e-5)
    bands = w.time_detail_bands()
    assert len(bands) == 3 * 2 * 3  # planes x levels x orientations
    ref = sum(np.mean((np.asarray(b)[..., 2:] - 2 * np.asarray(b)[..., 1:-1] + np.asarray(b)[..., :-2]) ** 2)
              for b in bands if b.shape[-1] >= 3)
    np.testing.assert_allclose(TimeSmoothness(weight=1.0, directional=True)(None, None, w), ref, rtol=1e-5, atol=1e-9)
    g = jax.grad(lambda f: TimeSmoothness(weight=1.0)(None, None, f) + TimeL1(weight=1.0)(None, None, f))(w)
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(g))
