"""PSNR and SSIM against closed forms, NumPy and skimage."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skimage.data
import skimage.filters
import skimage.transform
from skimage.metrics import structural_similarity

from frugal_jax.metrics import gaussian_taps, masked_psnr, masked_ssim, psnr, ssim, ssim_map


def skimage_ssim(a, b, data_range=1.0):
    return structural_similarity(
        np.asarray(a, np.float64),
        np.asarray(b, np.float64),
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        data_range=data_range,
        channel_axis=-1,
    )


def noisy_pair(rng, shape, noise=0.1):
    a = rng.random(shape)
    b = np.clip(a + noise * rng.standard_normal(shape), 0.0, 1.0)
    return a.astype(np.float32), b.astype(np.float32)


# ---------------------------------------------------------------- PSNR


def test_psnr_constant_offset_is_20db():
    gt = np.full((8, 9, 3), 0.3, np.float32)
    assert float(psnr(gt + 0.1, gt)) == pytest.approx(20.0, abs=1e-4)
    # data_range scales: offset 0.1 of range 2 -> 20 log10(20) dB
    assert float(psnr(gt + 0.1, gt, data_range=2.0)) == pytest.approx(20 * np.log10(20), abs=1e-4)


def test_psnr_matches_numpy_and_batches():
    rng = np.random.default_rng(0)
    a, b = noisy_pair(rng, (2, 16, 17, 3))
    ref = [-10 * np.log10(np.mean((a[i].astype(np.float64) - b[i]) ** 2)) for i in range(2)]
    np.testing.assert_allclose(np.asarray(psnr(a, b)), ref, rtol=1e-5)
    assert psnr(a, b).shape == (2,)


def test_psnr_identical_is_inf():
    a = np.ones((4, 4, 3), np.float32)
    assert np.isinf(float(psnr(a, a)))


def test_masked_psnr_averages_over_mask_only():
    rng = np.random.default_rng(1)
    a, b = noisy_pair(rng, (20, 24, 3))
    mask = rng.random((20, 24)) > 0.6
    d = (a.astype(np.float64) - b)[mask]
    ref = -10 * np.log10(np.mean(d**2))
    assert float(psnr(a, b, mask=mask)) == pytest.approx(ref, abs=1e-4)
    assert float(masked_psnr(a, b, mask.astype(np.float32))) == pytest.approx(ref, abs=1e-4)
    # errors outside the mask do not count
    b2 = np.where(mask[..., None], b, 0.0)
    assert float(masked_psnr(a, b2, mask)) == pytest.approx(ref, abs=1e-4)
    # one (H, W) mask for a batch, and a (H, W, 1) mask
    batch = psnr(np.stack([a, a]), np.stack([b, b2]), mask=mask)
    np.testing.assert_allclose(np.asarray(batch), [ref, ref], atol=1e-4)
    assert float(psnr(a, b, mask=mask[..., None])) == pytest.approx(ref, abs=1e-4)


# ---------------------------------------------------------------- SSIM


def test_gaussian_taps_match_skimage_window():
    taps = gaussian_taps(1.5)
    assert taps.shape == (11,)
    impulse = np.zeros(31)
    impulse[15] = 1.0
    blurred = skimage.filters.gaussian(impulse, sigma=1.5, truncate=3.5, mode="reflect")
    np.testing.assert_allclose(blurred[10:21], taps, atol=1e-12)


@pytest.mark.parametrize(
    "shape", [(11, 11, 1), (12, 13, 3), (31, 17, 1), (40, 53, 3), (64, 64, 3)]
)
def test_ssim_matches_skimage_random(shape):
    rng = np.random.default_rng(sum(shape))
    a, b = noisy_pair(rng, shape)
    assert float(ssim(a, b)) == pytest.approx(skimage_ssim(a, b), abs=1e-4)


def test_ssim_data_range_and_structure():
    rng = np.random.default_rng(3)
    a, b = noisy_pair(rng, (24, 24, 3), noise=0.3)
    assert float(ssim(a * 255, b * 255, data_range=255.0)) == pytest.approx(
        skimage_ssim(a * 255, b * 255, data_range=255.0), abs=1e-4
    )
    assert float(ssim(a, a)) == pytest.approx(1.0, abs=1e-6)


def _real_images():
    astro = skimage.transform.resize(skimage.data.astronaut(), (96, 96), anti_aliasing=True)
    coffee = skimage.transform.resize(skimage.data.coffee(), (75, 101), anti_aliasing=True)
    camera = skimage.transform.resize(skimage.data.camera(), (64, 80), anti_aliasing=True)[..., None]
    return [astro, coffee, camera]


@pytest.mark.parametrize("index", [0, 1, 2])
def test_ssim_matches_skimage_real_images(index):
    img = _real_images()[index]
    rng = np.random.default_rng(index)
    noisy = np.clip(img + 0.05 * rng.standard_normal(img.shape), 0, 1)
    blurred = skimage.filters.gaussian(img, sigma=1.2, channel_axis=-1)
    for other in (noisy, blurred):
        ours = float(ssim(img.astype(np.float32), other.astype(np.float32)))
        assert ours == pytest.approx(skimage_ssim(img, other), abs=1e-4)


def test_ssim_batched_and_jitted():
    rng = np.random.default_rng(4)
    a, b = noisy_pair(rng, (3, 20, 22, 3))
    batched = np.asarray(jax.jit(ssim)(a, b))
    ref = [skimage_ssim(a[i], b[i]) for i in range(3)]
    np.testing.assert_allclose(batched, ref, atol=1e-4)
    assert ssim_map(a, b).shape == (3, 10, 12, 3)


def test_ssim_gradient_finite():
    rng = np.random.default_rng(5)
    a, b = noisy_pair(rng, (16, 16, 3))
    g = jax.grad(lambda x: ssim(x, jnp.asarray(b)))(jnp.asarray(a))
    assert np.all(np.isfinite(np.asarray(g)))


def test_ssim_refuses_small_or_mismatched():
    with pytest.raises(ValueError, match="smaller"):
        ssim(np.zeros((10, 20, 3)), np.zeros((10, 20, 3)))
    with pytest.raises(ValueError, match="differ"):
        ssim(np.zeros((20, 20, 3)), np.zeros((20, 20, 1)))


def test_masked_ssim_is_regnerf_composite():
    rng = np.random.default_rng(6)
    a, b = noisy_pair(rng, (30, 34, 3))
    mask = np.zeros((30, 34), bool)
    mask[5:25, 8:30] = True
    m = mask[..., None].astype(np.float64)
    for bg in (1.0, 0.0):
        ref = skimage_ssim(a * m + bg * (1 - m), b * m + bg * (1 - m))
        assert float(masked_ssim(a, b, mask, background=bg)) == pytest.approx(ref, abs=1e-4)
