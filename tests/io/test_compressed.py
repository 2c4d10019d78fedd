"""Compressed fields: thresholding, exact round trip of what is kept, refusal of bad files."""

import jax
import numpy as np
import pytest

from frugal_jax.fields.planes import kplanes_field
from frugal_jax.fields.waveplanes import WavePlanes
from frugal_jax.io.compressed import load_compressed, raw_bytes, save_compressed, threshold_coefficients

BOX = np.array([[-1.0] * 3, [1.0] * 3])


@pytest.fixture(scope="module")
def field():
    f = WavePlanes(BOX, (16, 16, 16, 8), key=jax.random.PRNGKey(0), n_features=4, levels=2, wavelet="db2",
                   decoder_width=8, decoder_layers=1)
    noise = jax.random.normal(jax.random.PRNGKey(1), (1,))[0]
    return jax.tree_util.tree_map(lambda x: x + 0.05 * noise * np.sign(x.sum() + 1e-3), f)


def _arrays(f):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(f)]


def test_round_trip_keeps_exactly_the_large_coefficients(field, tmp_path):
    th = 0.1
    stats = save_compressed(tmp_path / "f.xz", field, th)
    back = load_compressed(tmp_path / "f.xz", field)
    want = threshold_coefficients(field, th)
    for a, b in zip(_arrays(back), _arrays(want)):
        np.testing.assert_array_equal(a, b)
    coeffs = np.concatenate([np.asarray(c).ravel() for c in jax.tree_util.tree_leaves(field.coeffs)])
    assert stats["kept_fraction"] == pytest.approx(np.mean(np.abs(coeffs) >= th))
    assert stats["raw_bytes"] == raw_bytes(field) == sum(a.nbytes for a in _arrays(field))
    assert stats["compressed_bytes"] == (tmp_path / "f.xz").stat().st_size
    # the decoder is stored densely and exactly
    np.testing.assert_array_equal(back.decoder.sigma.weight, field.decoder.sigma.weight)


def test_zero_threshold_is_lossless_and_kplanes_is_dense(field, tmp_path):
    save_compressed(tmp_path / "f.xz", field, 0.0)
    for a, b in zip(_arrays(load_compressed(tmp_path / "f.xz", field)), _arrays(field)):
        np.testing.assert_array_equal(a, b)
    k = kplanes_field(BOX, (4, 4, 4, 4), key=jax.random.PRNGKey(0), n_features=2, decoder_width=4, decoder_layers=1)
    stats = save_compressed(tmp_path / "k.xz", k, 0.5)
    assert stats["total_coefficients"] == 0  # nothing thresholded: K-Planes has no coefficients
    for a, b in zip(_arrays(load_compressed(tmp_path / "k.xz", k)), _arrays(k)):
        np.testing.assert_array_equal(a, b)


def test_bad_files_are_refused_with_the_path(field, tmp_path):
    path = tmp_path / "f.xz"
    save_compressed(path, field, 0.1)
    data = path.read_bytes()
    (tmp_path / "cut.xz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="cut.xz.*truncated or corrupt"):
        load_compressed(tmp_path / "cut.xz", field)
    (tmp_path / "junk.xz").write_bytes(b"hello")
    with pytest.raises(ValueError, match="junk.xz.*bad header"):
        load_compressed(tmp_path / "junk.xz", field)
    other = WavePlanes(BOX, (8, 8, 8, 8), key=jax.random.PRNGKey(0), n_features=4, levels=2, wavelet="db2",
                       decoder_width=8, decoder_layers=1)
    with pytest.raises(ValueError, match="f.xz.*shape"):
        load_compressed(path, other)
