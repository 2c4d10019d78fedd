"""Plane fields: axes (time along axis 1 of space-time planes), fusion formulas, WavePlanes coding."""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import pywt

from frugal_jax.fields.planes import (DYNAMIC_AXES, LinearDecoder, PlaneField, fuse, kplanes_field,
                                      space_plane_ids, time_plane_ids, time_reduced)
from frugal_jax.fields.waveplanes import WavePlanes, decode_plane, encode_plane, level_scales
from frugal_jax.math import trunc_exp

BOX = np.array([[-1.0] * 3, [1.0] * 3])


def _field_with(planes, fusion="hp"):
    dec = LinearDecoder(planes[0].shape[-1], width=8, hidden_layers=1, key=jax.random.PRNGKey(0))
    return PlaneField((tuple(planes),), dec, jnp.asarray(BOX, jnp.float32), DYNAMIC_AXES, fusion)


def test_plane_order_is_the_codes():
    assert DYNAMIC_AXES == ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
    assert space_plane_ids(DYNAMIC_AXES) == (0, 1, 3) and time_plane_ids(DYNAMIC_AXES) == (2, 4, 5)


def test_space_time_plane_samples_time_along_its_second_axis():
    """An xt plane of shape (n_x, n_t) that varies only along t: features follow t, not x."""
    nx, nt = 5, 9
    ramp = np.broadcast_to(np.linspace(0.0, 2.0, nt)[None, :, None], (nx, nt, 1)).astype(np.float32)
    planes = [jnp.ones((nx, nx, 1)), jnp.ones((nx, nx, 1)), jnp.asarray(ramp), jnp.ones((nx, nx, 1)),
              jnp.ones((nx, nt, 1)), jnp.ones((nx, nt, 1))]
    f = _field_with(planes)
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (50, 3)).astype(np.float32)
    t = rng.uniform(0, 1, 50).astype(np.float32)
    feat = np.asarray(f.features(jnp.asarray(x), jnp.asarray(t)))[:, 0]
    np.testing.assert_allclose(feat, 2.0 * t, atol=1e-5)  # linear in t: bilinear lookup is exact
    # the code's layout, (time, space) sampled as (space, time): the same ramp then follows x, not t
    swapped = list(planes)
    swapped[2] = jnp.asarray(np.ascontiguousarray(np.swapaxes(ramp, 0, 1)[:nx, :nx]))
    feat_swapped = np.asarray(_field_with(swapped).features(jnp.asarray(x), jnp.asarray(t)))[:, 0]
    np.testing.assert_allclose(feat_swapped, 2.0 * (x[:, 0] + 1) / 2 * (nx - 1) / (nt - 1), atol=1e-5)


def test_fusion_formulas_against_numpy():
    rng = np.random.default_rng(1)
    space = [rng.uniform(0.1, 1.0, (20, 4)) for _ in range(3)]
    time = [rng.uniform(0.1, 1.0, (20, 4)) for _ in range(3)]
    time[0][:5] = 0.0            # one plane zero: ZMM treats it as 1
    for tp in time:
        tp[5:8] = 0.0            # all three zero: ZMM gives 0
    S = np.prod(space, axis=0)
    hp = S * np.prod(time, axis=0)
    np.testing.assert_allclose(fuse("hp", space, time), hp, rtol=1e-6)
    gated = np.prod([np.where(tp == 0, 1.0, tp) for tp in time], axis=0)
    agreed = np.prod([(tp == 0).astype(float) for tp in time], axis=0)
    np.testing.assert_allclose(fuse("zmm", space, time), S * gated * (1 - agreed), rtol=1e-6)
    assert np.all(np.asarray(fuse("zmm", space, time))[5:8] == 0)
    np.testing.assert_allclose(np.asarray(fuse("zmm", space, time))[:5], (S * time[1] * time[2])[:5], rtol=1e-6)
    np.testing.assert_allclose(fuse("zam", space, time), hp * np.mean(time, axis=0), rtol=1e-6)
    with pytest.raises(ValueError, match="unknown fusion"):
        fuse("add", space, time)


def test_linear_decoder_is_linear_in_features():
    dec = LinearDecoder(6, width=16, hidden_layers=2, key=jax.random.PRNGKey(3))
    f = jax.random.normal(jax.random.PRNGKey(4), (7, 6))
    d = jnp.tile(jnp.array([[0.0, 0.0, 1.0]]), (7, 1))
    basis = dec.basis((d + 1) * 0.5).reshape(7, 3, 6)
    logits = np.einsum("pcf,pf->pc", np.asarray(basis), np.asarray(f))
    np.testing.assert_allclose(dec.rgb(f, d), 1 / (1 + np.exp(-logits)), rtol=1e-5)
    s = np.asarray(f) @ np.asarray(dec.sigma.weight).T + np.asarray(dec.sigma.bias)
    np.testing.assert_allclose(dec.density(f), np.exp(s[:, 0] - 1.0), rtol=1e-5)


def test_trunc_exp_value_and_bounded_gradient():
    x = jnp.array([-3.0, 0.5, 20.0, 200.0])
    np.testing.assert_allclose(trunc_exp(x)[:3], np.exp([-3.0, 0.5, 20.0]), rtol=1e-6)
    assert np.isfinite(np.asarray(trunc_exp(x))).all()
    g = jax.vmap(jax.grad(trunc_exp))(x)
    np.testing.assert_allclose(g, np.exp(np.clip([-3.0, 0.5, 20.0, 200.0], -15, 15)), rtol=1e-6)


@pytest.mark.parametrize("wavelet,levels", [("haar", 1), ("db2", 2), ("coif4", 2), ("bior4.4", 3)])
def test_plane_coding_matches_pywavelets(wavelet, levels):
    rng = np.random.default_rng(levels)
    signal = rng.uniform(0.1, 0.5, (3, 16, 8)).astype(np.float32)
    scales = level_scales(levels)
    stored = encode_plane(jnp.asarray(signal), wavelet, levels, scales)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = pywt.wavedec2(signal.astype(np.float64), wavelet, mode="periodization", level=levels)
    np.testing.assert_allclose(stored[0] * scales[0], ref[0], atol=1e-5)
    for k, mine, theirs in zip(scales[1:], stored[1:], ref[1:]):
        for a, b in zip(mine, theirs):
            np.testing.assert_allclose(a * k, b, atol=1e-5)  # stored = coefficient / level scale
    fine, coarse = decode_plane(stored, wavelet, scales, offset=0.0)
    np.testing.assert_allclose(np.moveaxis(np.asarray(fine), -1, 0), signal, atol=1e-5)
    coarse_ref = pywt.waverec2(ref[:-1], wavelet, mode="periodization") if levels > 1 else ref[0]
    np.testing.assert_allclose(np.moveaxis(np.asarray(coarse), -1, 0), coarse_ref, atol=1e-5)


def test_waveplanes_init_static_split_and_shapes():
    f = WavePlanes(BOX, (16, 16, 16, 8), key=jax.random.PRNGKey(0), n_features=4, levels=2, wavelet="db2",
                   decoder_width=8, decoder_layers=1)
    fine, coarse = f.decode().planes
    for i, (p, c) in enumerate(zip(fine, coarse)):
        a, b = DYNAMIC_AXES[i]
        assert p.shape == ((16, 16, 4) if b != 3 else (16, 8, 4)) and c.shape == (p.shape[0] // 2, p.shape[1] // 2, 4)
        if i in time_plane_ids(DYNAMIC_AXES):
            np.testing.assert_allclose(p, 1.0, atol=1e-6)  # identity at init
        else:
            assert 0.1 - 1e-5 <= float(p.min()) and float(p.max()) <= 0.5 + 1e-5
    moved = jax.tree_util.tree_map(lambda x: x + 0.3, f)
    still = moved.static_only()
    for i in time_plane_ids(DYNAMIC_AXES):
        np.testing.assert_allclose(still.decode().planes[0][i], 1.0, atol=1e-6)
    for i in space_plane_ids(DYNAMIC_AXES):
        np.testing.assert_array_equal(still.decode().planes[0][i], moved.decode().planes[0][i])
    with pytest.raises(ValueError, match="divisible by 2"):
        WavePlanes(BOX, (18, 16, 16, 8), key=jax.random.PRNGKey(0), levels=2)
    with pytest.raises(ValueError, match="level_scale"):
        WavePlanes(BOX, (16, 16, 16, 8), key=jax.random.PRNGKey(0), levels=2, level_scale=(1.0, 0.5))


def test_kplanes_multiscale_space_only():
    f = kplanes_field(BOX, (4, 4, 4, 6), key=jax.random.PRNGKey(0), n_features=2, multiscale=(1, 2, 4),
                      decoder_width=8, decoder_layers=1)
    assert [s[0].shape for s in f.planes] == [(4, 4, 2), (8, 8, 2), (16, 16, 2)]
    assert [s[2].shape for s in f.planes] == [(4, 6, 2), (8, 6, 2), (16, 6, 2)]  # time resolution unchanged
    assert float(f.time_l1()) == 0.0  # time planes start at the identity
    x = jnp.zeros((3, 3))
    assert f.features(x, jnp.zeros(3)).shape == (3, 6)
    with pytest.raises(ValueError, match="needs times"):
        f.features(x)


@pytest.mark.parametrize("reduce", ["median", "mean"])
def test_time_reduced_planes_against_numpy(reduce):
    plane = jax.random.normal(jax.random.PRNGKey(3), (5, 7, 3))
    ref = getattr(np, reduce)(np.asarray(plane, np.float64), axis=1, keepdims=True)
    np.testing.assert_allclose(time_reduced(plane, reduce), np.broadcast_to(ref, plane.shape), atol=1e-6)
    np.testing.assert_array_equal(time_reduced(plane, "identity"), np.ones(plane.shape))
    with pytest.raises(ValueError, match="unknown static split"):
        time_reduced(plane, "zero")


def test_median_static_split_is_gauge_free():
    """A time-constant factor moved from the xy plane into the xt plane leaves the full field and its
    median static part unchanged; the identity split rescales the static content by that factor."""
    f = kplanes_field(BOX, (6, 6, 6, 8), key=jax.random.PRNGKey(0), n_features=3, multiscale=(1,),
                      decoder_width=8, decoder_layers=1)
    key = jax.random.PRNGKey(1)
    xy, xz, xt, yz, yt, zt = (p + 0.3 * jax.random.normal(k, p.shape) for p, k in zip(f.planes[0], jax.random.split(key, 6)))
    c = jnp.asarray([0.6, 1.3, 2.0])  # a factor per feature, constant in time (and space, so that it
    # commutes with bilinear interpolation)
    base = eqx.tree_at(lambda g: g.planes, f, ((xy, xz, xt, yz, yt, zt),))
    moved = eqx.tree_at(lambda g: g.planes, f, ((xy / c, xz, xt * c, yz, yt, zt),))
    x = jax.random.uniform(jax.random.PRNGKey(2), (64, 3), minval=-0.9, maxval=0.9)
    t = jax.random.uniform(jax.random.PRNGKey(4), (64,))
    np.testing.assert_allclose(moved.features(x, t), base.features(x, t), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(moved.static_only("median").features(x, t), base.static_only("median").features(x, t),
                               rtol=1e-5, atol=1e-6)
    assert np.abs(moved.static_only().features(x, t) - base.static_only().features(x, t)).max() > 1e-2


def test_waveplanes_time_median_split_keeps_space_planes():
    f = WavePlanes(BOX, (16, 16, 16, 8), key=jax.random.PRNGKey(0), n_features=4, levels=2, wavelet="db2",
                   decoder_width=8, decoder_layers=1)
    moved = jax.tree_util.tree_map(lambda x: x + 0.05 * jnp.cos(jnp.arange(x.size).reshape(x.shape)), f)
    still, planes = moved.static_only("median"), moved.decode().planes
    assert isinstance(still, PlaneField)
    for scale, ref in zip(still.planes, planes):
        for i in space_plane_ids(DYNAMIC_AXES):
            np.testing.assert_array_equal(scale[i], ref[i])
        for i in time_plane_ids(DYNAMIC_AXES):
            np.testing.assert_allclose(scale[i], np.broadcast_to(np.median(ref[i], axis=1, keepdims=True), ref[i].shape))
