"""frugal_jax.wavelets against PyWavelets (mode periodization), the oracle for every number here."""

from __future__ import annotations

import json
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import pywt

from frugal_jax import wavelets

MODE = "periodization"
WAVELETS = ["haar", "db2", "coif4", "bior4.4", "sym5", "rbio2.2", "db8"]
SHAPES = [(32, 32), (33, 29), (64, 48), (17, 17)]
LEVELS = [1, 2, 3]
ORTHOGONAL = ["haar", "db2", "db8", "sym5", "coif4"]
TOL = 1e-5  # float32 against float64 pywt

# pywt and wavedec2 both warn when a level is above max_level (e.g. coif4 on 17x17).
pytestmark = pytest.mark.filterwarnings("ignore:.*boundary effects")


def _rng(*key):
    return np.random.default_rng(zlib.crc32(repr(key).encode()))


def _flat(coeffs) -> list[np.ndarray]:
    """wavedec2 layout -> list of arrays in order cA_n, cH_n, cV_n, cD_n, ..., cD_1."""
    out = [np.asarray(coeffs[0])]
    for d in coeffs[1:]:
        out += [np.asarray(c) for c in d]
    return out


def _assert_coeffs_close(got, ref, atol):
    got, ref = _flat(got), _flat(ref)
    assert len(got) == len(ref)
    for g, r in zip(got, ref):
        assert g.shape == r.shape
        np.testing.assert_allclose(g, r, rtol=0, atol=atol)


# ------------------------------------------------------------------------- filter file


def test_filter_file_equals_pywt_filter_banks():
    with open(wavelets._FILTERS_PATH) as fh:
        stored = json.load(fh)["wavelets"]
    required = (["haar"] + [f"db{k}" for k in range(1, 21)] + [f"sym{k}" for k in range(2, 21)]
                + [f"coif{k}" for k in range(1, 18)] + pywt.wavelist("bior") + pywt.wavelist("rbio"))
    assert set(required) <= set(stored)
    for name, entry in stored.items():
        w = pywt.Wavelet(name)
        for key, ref in zip(("dec_lo", "dec_hi", "rec_lo", "rec_hi"), w.filter_bank):
            np.testing.assert_allclose(entry[key], ref, rtol=0, atol=1e-12, err_msg=f"{name} {key}")
        assert entry["orthogonal"] == w.orthogonal
        assert len(entry["dec_lo"]) == w.dec_len


def test_filter_bank_and_wavelist():
    dec_lo, dec_hi, rec_lo, rec_hi = wavelets.filter_bank("db3")
    np.testing.assert_array_equal(dec_lo, pywt.Wavelet("db3").dec_lo)
    np.testing.assert_array_equal(rec_hi, pywt.Wavelet("db3").rec_hi)
    assert wavelets.wavelist("bior") == pywt.wavelist("bior")
    assert wavelets.wavelist("coif") == [f"coif{k}" for k in range(1, 18)]
    assert "haar" in wavelets.wavelist() and wavelets.is_orthogonal("sym4")
    assert not wavelets.is_orthogonal("bior2.2")


# ---------------------------------------------------------------- against PyWavelets


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("wavelet", WAVELETS)
def test_wavedec2_waverec2_match_pywt(wavelet, shape):
    """Levels 1-3 on even and odd sizes with batched leading axes (2, 3): forward, inverse, reconstruction."""
    x = _rng(wavelet, shape).uniform(-1.0, 1.0, (2, 3) + shape)
    for level in LEVELS:
        ref = pywt.wavedec2(x, wavelet, mode=MODE, level=level)
        got = wavelets.wavedec2(x.astype(np.float32), wavelet, level)
        assert got[0].dtype == jnp.float32
        _assert_coeffs_close(got, ref, TOL)

        rec_ref = pywt.waverec2(ref, wavelet, mode=MODE)
        rec = np.asarray(wavelets.waverec2(got, wavelet))
        even = tuple(n + n % 2 for n in shape)
        assert rec.shape == rec_ref.shape == (2, 3) + even  # odd sizes come back one larger, as in pywt
        np.testing.assert_allclose(rec, rec_ref, rtol=0, atol=TOL)
        # perfect reconstruction; the extra row / column repeats the last one
        np.testing.assert_allclose(rec[..., : shape[0], : shape[1]], x, rtol=0, atol=TOL)
        if shape[0] % 2:
            np.testing.assert_allclose(rec[..., -1, : shape[1]], x[..., -1, :], rtol=0, atol=TOL)


@pytest.mark.parametrize("wavelet", ["haar", "db2", "coif4", "bior4.4", "db20", "bior3.9"])
@pytest.mark.parametrize("shape", [(8, 6), (7, 5), (3, 2), (1, 1)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_dwt2_idwt2_match_pywt_including_filters_longer_than_signal(wavelet, shape):
    x = _rng("dwt2", wavelet, shape).uniform(-1.0, 1.0, shape)
    c_a, (c_h, c_v, c_d) = wavelets.dwt2(x, wavelet)
    r_a, (r_h, r_v, r_d) = pywt.dwt2(x, wavelet, mode=MODE)
    for g, r in zip((c_a, c_h, c_v, c_d), (r_a, r_h, r_v, r_d)):
        assert g.shape == r.shape
        np.testing.assert_allclose(np.asarray(g), r, rtol=0, atol=TOL)
    rec = wavelets.idwt2((c_a, (c_h, c_v, c_d)), wavelet)
    np.testing.assert_allclose(np.asarray(rec), pywt.idwt2((r_a, (r_h, r_v, r_d)), wavelet, mode=MODE), atol=TOL)


def test_detail_orientation_is_pywt_layout():
    """cH responds to changes down the rows (horizontal edges), cV to changes along a row."""
    rows = np.tile(np.array([1.0, -1.0] * 4)[:, None], (1, 8))  # varies along axis -2
    c_a, (c_h, c_v, c_d) = wavelets.dwt2(rows, "haar")
    assert np.abs(np.asarray(c_h)).min() > 1.0
    np.testing.assert_allclose(np.asarray(c_v), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(c_d), 0.0, atol=1e-6)
    _, (c_h, c_v, _) = wavelets.dwt2(rows.T, "haar")
    assert np.abs(np.asarray(c_v)).min() > 1.0
    np.testing.assert_allclose(np.asarray(c_h), 0.0, atol=1e-6)


def test_float64_matches_pywt_exactly():
    x = _rng("x64").normal(size=(33, 20))
    with jax.enable_x64(True):
        got = wavelets.wavedec2(x, "coif4", 2)
        assert got[0].dtype == jnp.float64
        _assert_coeffs_close(got, pywt.wavedec2(x, "coif4", mode=MODE, level=2), 1e-12)
        np.testing.assert_allclose(np.asarray(wavelets.waverec2(got, "coif4"))[:33], x, atol=1e-12)


def test_default_dtype_is_float32():
    assert wavelets.wavedec2(np.ones((8, 8), np.int32), "db2", 1)[0].dtype == jnp.float32
    assert wavelets.wavedec2(np.ones((8, 8)), "db2", 1)[0].dtype == jnp.float32  # x64 off


# -------------------------------------------------------------------------- levels


def test_max_level_matches_pywt():
    for wavelet in ["haar", "db2", "db8", "coif4", "bior4.4", "bior3.1", "sym20"]:
        dec_len = pywt.Wavelet(wavelet).dec_len
        for n in [1, 2, 3, 5, 7, 8, 15, 16, 17, 23, 24, 47, 48, 100, 512, 1000]:
            assert wavelets.max_level(n, wavelet) == pywt.dwt_max_level(n, dec_len), (wavelet, n)
        for shape in [(32, 32), (33, 29), (64, 48), (3, 200, 96)]:
            assert wavelets.max_level(shape, wavelet) == pywt.dwtn_max_level(shape[-2:], wavelet)


def test_level_none_is_max_level_and_level_zero_is_identity():
    x = _rng("lvl").normal(size=(40, 24)).astype(np.float32)
    got = wavelets.wavedec2(x, "db2")
    _assert_coeffs_close(got, pywt.wavedec2(x, "db2", mode=MODE), TOL)
    assert len(got) == 1 + wavelets.max_level(x.shape, "db2")
    zero = wavelets.wavedec2(x, "db2", 0)
    assert len(zero) == 1
    np.testing.assert_array_equal(np.asarray(wavelets.waverec2(zero, "db2")), x)


def test_level_above_max_level_warns_like_pywt():
    with pytest.warns(UserWarning, match="boundary effects"):
        wavelets.wavedec2(np.ones((8, 8)), "db4", 2)


def test_bad_input_raises_value_errors_naming_the_problem():
    x = np.ones((16, 16), np.float32)
    with pytest.raises(ValueError, match="unknown wavelet 'db0'"):
        wavelets.wavedec2(x, "db0", 1)
    with pytest.raises(ValueError, match="unknown wavelet 'dmey'"):
        wavelets.dwt2(x, "dmey")
    with pytest.raises(ValueError, match="wavelet name"):
        wavelets.dwt2(x, 3)
    with pytest.raises(ValueError, match="level must be >= 0, got -1"):
        wavelets.wavedec2(x, "haar", -1)
    with pytest.raises(ValueError, match="level must be an integer"):
        wavelets.wavedec2(x, "haar", 1.5)
    with pytest.raises(ValueError, match="mode='periodization'"):
        wavelets.wavedec2(x, "haar", 1, mode="symmetric")
    with pytest.raises(ValueError, match="at least 2 axes"):
        wavelets.dwt2(np.ones(8), "haar")
    with pytest.raises(ValueError, match="unknown wavelet"):
        wavelets.max_level(16, "nope")
    coeffs = wavelets.wavedec2(x, "haar", 2)
    with pytest.raises(ValueError, match="level 1 details have plane shape"):
        wavelets.waverec2([coeffs[0], coeffs[1], tuple(c[..., :4, :4] for c in coeffs[2])], "haar")
    with pytest.raises(ValueError, match="3-tuple"):
        wavelets.waverec2([coeffs[0], coeffs[1][:2]], "haar")
    np.testing.assert_allclose(np.asarray(wavelets.idwt2((np.ones((4, 4)), None), "haar")),
                               pywt.idwt2((np.ones((4, 4)), (None, None, None)), "haar", mode=MODE), atol=1e-6)
    with pytest.raises(ValueError, match="one shape"):
        wavelets.idwt2((np.ones((4, 4)), (np.ones((4, 4)), np.ones((4, 3)), None)), "haar")


def test_none_details_are_zeros():
    x = _rng("none").normal(size=(3, 20, 16)).astype(np.float32)
    coeffs = wavelets.wavedec2(x, "bior4.4", 2)
    zeroed = coeffs[:-1] + [tuple(jnp.zeros_like(c) for c in coeffs[-1])]
    ref = np.asarray(wavelets.waverec2(zeroed, "bior4.4"))
    np.testing.assert_allclose(np.asarray(wavelets.waverec2(coeffs[:-1] + [None], "bior4.4")), ref, atol=1e-6)
    part = coeffs[:-1] + [(None, coeffs[-1][1], None)]
    part_ref = coeffs[:-1] + [(jnp.zeros_like(coeffs[-1][0]), coeffs[-1][1], jnp.zeros_like(coeffs[-1][2]))]
    np.testing.assert_allclose(np.asarray(wavelets.waverec2(part, "bior4.4")),
                               np.asarray(wavelets.waverec2(part_ref, "bior4.4")), atol=1e-6)


# ---------------------------------------------------------- gradients, adjoint, jit


def _inner(a, b):
    return sum(float(np.vdot(np.asarray(p, np.float64), np.asarray(q, np.float64))) for p, q in zip(_flat(a), _flat(b)))


@pytest.mark.parametrize("wavelet", ORTHOGONAL)
def test_orthogonal_idwt_is_adjoint_of_dwt(wavelet):
    """<wavedec2(x), y> == <x, waverec2(y)>, and the VJP of wavedec2 is waverec2 (even sizes, 3 levels)."""
    rng = _rng("adj", wavelet)
    x = rng.normal(size=(2, 64, 48)).astype(np.float32)
    level = 3
    coeffs = wavelets.wavedec2(x, wavelet, level)
    y = jax.tree_util.tree_map(lambda c: jnp.asarray(rng.normal(size=c.shape), jnp.float32), coeffs)
    lhs = _inner(coeffs, y)
    rhs = float(np.vdot(x.astype(np.float64), np.asarray(wavelets.waverec2(y, wavelet), np.float64)))
    assert abs(lhs - rhs) <= 1e-4 * (1.0 + abs(lhs))

    _, vjp = jax.vjp(lambda v: wavelets.wavedec2(v, wavelet, level), jnp.asarray(x))
    (grad,) = vjp(y)
    assert np.all(np.isfinite(np.asarray(grad)))
    np.testing.assert_allclose(np.asarray(grad), np.asarray(wavelets.waverec2(y, wavelet)), atol=1e-5)


@pytest.mark.parametrize("shape", [(7, 5), (33, 29)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_adjoint_on_odd_sizes_folds_the_repeated_sample(shape):
    """On odd sizes dwt2 first repeats the last row / column, so its adjoint adds idwt2's extra row / column back."""
    rng = _rng("odd", shape)
    x = rng.normal(size=shape).astype(np.float32)
    c_a, _ = wavelets.dwt2(x, "db2")
    y = [jnp.asarray(rng.normal(size=c_a.shape), jnp.float32) for _ in range(4)]
    _, vjp = jax.vjp(lambda v: wavelets.dwt2(v, "db2"), jnp.asarray(x))
    (grad,) = vjp((y[0], tuple(y[1:])))
    back = np.asarray(wavelets.idwt2((y[0], tuple(y[1:])), "db2"), np.float64)
    h, w = shape
    back[h - 1, :] += back[h, :]  # fold the extension's row (odd h) ...
    back[:, w - 1] += back[:, w]  # ... and column (odd w)
    np.testing.assert_allclose(np.asarray(grad), back[:h, :w], atol=1e-5)


@pytest.mark.parametrize("order", ["1.3", "2.4", "4.4", "6.8"])
def test_bior_analysis_adjoint_is_rbio_synthesis(order):
    rng = _rng("bior", order)
    x = rng.normal(size=(32, 24)).astype(np.float32)
    c_a, _ = wavelets.dwt2(x, f"bior{order}")
    y = [jnp.asarray(rng.normal(size=c_a.shape), jnp.float32) for _ in range(4)]
    _, vjp = jax.vjp(lambda v: wavelets.dwt2(v, f"bior{order}"), jnp.asarray(x))
    (grad,) = vjp((y[0], tuple(y[1:])))
    np.testing.assert_allclose(np.asarray(grad), np.asarray(wavelets.idwt2((y[0], tuple(y[1:])), f"rbio{order}")),
                               atol=1e-5)


def test_gradients_through_waverec2_are_finite_and_exact():
    """d/dcoeffs of <waverec2(c), t> is wavedec2's adjoint applied to t: check against pywt's coefficients of t for haar."""
    rng = _rng("grad")
    target = rng.normal(size=(2, 32, 32)).astype(np.float32)
    coeffs = wavelets.wavedec2(jnp.zeros((2, 32, 32)), "haar", 3)
    grads = jax.jit(jax.grad(lambda c: jnp.sum(wavelets.waverec2(c, "haar") * target)))(coeffs)
    assert all(np.all(np.isfinite(g)) for g in _flat(grads))
    _assert_coeffs_close(grads, pywt.wavedec2(target, "haar", mode=MODE, level=3), TOL)

    for wavelet in ["coif4", "bior4.4"]:  # through a full round trip on an odd size
        loss = lambda v: jnp.sum(wavelets.waverec2(wavelets.wavedec2(v, wavelet, 3), wavelet) ** 2)  # noqa: E731
        g = jax.jit(jax.grad(loss))(jnp.asarray(target[:, :17, :29]))
        assert np.all(np.isfinite(np.asarray(g)))


def test_jit_with_static_wavelet_and_level():
    x = jnp.asarray(_rng("jit").normal(size=(3, 33, 29)), jnp.float32)
    dec = jax.jit(wavelets.wavedec2, static_argnames=("wavelet", "level"))
    rec = jax.jit(wavelets.waverec2, static_argnames=("wavelet",))
    coeffs = dec(x, wavelet="db2", level=3)
    _assert_coeffs_close(coeffs, wavelets.wavedec2(x, "db2", 3), 1e-6)
    _assert_coeffs_close(coeffs, pywt.wavedec2(np.asarray(x), "db2", mode=MODE, level=3), TOL)
    out = rec(coeffs, wavelet="db2")
    np.testing.assert_allclose(np.asarray(out)[:, :33, :29], np.asarray(x), atol=TOL)

    roundtrip = jax.jit(lambda v: wavelets.waverec2(wavelets.wavedec2(v, "bior4.4", 2), "bior4.4"))
    np.testing.assert_allclose(np.asarray(roundtrip(x))[:, :33, :29], np.asarray(x), atol=TOL)
