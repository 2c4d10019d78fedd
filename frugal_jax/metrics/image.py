"""Image quality metrics: PSNR and SSIM in JAX, plus the DTU masked variants.

All functions take images with channels last, ``(..., H, W, C)``, and work on
NumPy or JAX arrays, inside or outside ``jit``. Leading axes are batch axes:
a metric of a batch of images is one value per image.

SSIM is the one of Wang et al. (2004) with the settings that
``skimage.metrics.structural_similarity(a, b, gaussian_weights=True,
sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1)``
uses, and it equals that function to float32 precision. skimage filters with
an 11-tap Gaussian (``truncate=3.5`` gives radius 5 at sigma 1.5), pads with
``mode='reflect'`` and then crops a border of 5 pixels from the SSIM map
before averaging it. Every pixel that survives the crop sees only pixels
inside the image, so the padding never reaches the mean: a *valid*
(unpadded) separable filter gives the same number with less work, and that
is what is computed here.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

__all__ = [
    "gaussian_taps",
    "masked_psnr",
    "masked_ssim",
    "mse_to_psnr",
    "psnr",
    "ssim",
    "ssim_map",
]


def mse_to_psnr(mse: ArrayLike, data_range: float = 1.0) -> Float[Array, "..."]:
    """PSNR in dB of a mean squared error: ``10 log10(data_range^2 / mse)``.

    Args:
        mse: mean squared error(s), any shape.
        data_range: the span of valid values (1 for images in [0, 1]).

    Returns:
        PSNR with the shape of ``mse``; ``inf`` where ``mse == 0``.
    """
    mse = jnp.asarray(mse, dtype=jnp.result_type(float, mse))
    # 20 log10(range) - 10 log10(mse), not log10(range^2 / mse): the gradient of the quotient
    # form goes through 1 / mse^2, which overflows float32 for mse below ~1e-19.
    return 20.0 * jnp.log10(jnp.asarray(data_range, mse.dtype)) - 10.0 * jnp.log10(mse)


def _channel_mask(mask: ArrayLike, shape: tuple[int, ...]) -> Array:
    """Broadcast a mask to image ``shape`` ``(..., H, W, C)``.

    A mask with as many axes as the images (e.g. ``(H, W, 1)``) is used as
    is; any other (``(H, W)``, ``(B, H, W)``) is per pixel and gets a channel axis.
    """
    mask = jnp.asarray(mask)
    if mask.ndim != len(shape):
        mask = mask[..., None]
    return jnp.broadcast_to(mask, shape)


def psnr(
    pred: ArrayLike,
    gt: ArrayLike,
    mask: ArrayLike | None = None,
    data_range: float = 1.0,
) -> Float[Array, "..."]:
    """Peak signal-to-noise ratio, ``-10 log10(mse / data_range^2)``.

    Args:
        pred: predicted image(s), ``(..., H, W, C)``.
        gt: reference image(s), same shape.
        mask: optional per-pixel weights or booleans, ``(H, W)``,
            ``(..., H, W)`` or with a channel axis ``(..., H, W, 1)``; the MSE then averages over masked pixels and all their
            channels only. An all-zero mask gives NaN.
        data_range: the span of valid values (1 for images in [0, 1]).

    Returns:
        PSNR in dB, shape ``(...)`` (a scalar for one image); ``inf`` for
        identical images.
    """
    pred, gt = jnp.asarray(pred), jnp.asarray(gt)
    sq = (pred - gt) ** 2
    axes = (-3, -2, -1)
    if mask is None:
        mse = jnp.mean(sq, axis=axes)
    else:
        weight = _channel_mask(mask, sq.shape).astype(sq.dtype)
        mse = jnp.sum(weight * sq, axis=axes) / jnp.sum(weight, axis=axes)
    return mse_to_psnr(mse, data_range)


def masked_psnr(pred: ArrayLike, gt: ArrayLike, mask: ArrayLike, data_range: float = 1.0):
    """PSNR on the object mask, the DTU convention of RegNeRF and FrugalNeRF.

    The squared error is averaged over the pixels with ``mask > 0.5`` (and
    all their channels), as RegNeRF's ``((rgb - rgb_hat)[mask == 1]**2).mean()``.

    Args:
        pred: predicted image(s), ``(..., H, W, C)``.
        gt: reference image(s), same shape.
        mask: object mask ``(..., H, W)``, boolean or in [0, 1].
        data_range: the span of valid values.

    Returns:
        PSNR in dB, shape ``(...)``.
    """
    return psnr(pred, gt, mask=jnp.asarray(mask) > 0.5, data_range=data_range)


def gaussian_taps(sigma: float = 1.5, truncate: float = 3.5) -> np.ndarray:
    """Normalised 1-D Gaussian filter taps, as ``scipy.ndimage`` builds them.

    Args:
        sigma: standard deviation in pixels.
        truncate: radius in standard deviations; the radius in pixels is
            ``int(truncate * sigma + 0.5)``.

    Returns:
        float64 taps, shape ``(2 r + 1,)``, summing to 1.
    """
    radius = int(truncate * sigma + 0.5)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    taps = np.exp(-0.5 * (x / sigma) ** 2)
    return taps / taps.sum()


def _blur_valid(x: Array, taps: np.ndarray) -> Array:
    """Separable Gaussian blur of ``(..., H, W, F)`` over H and W, without padding.

    Each of the F feature maps is filtered on its own (a depthwise
    convolution, one for each axis), giving ``(..., H - 2r, W - 2r, F)``.
    """
    lead, (h, w, f) = x.shape[:-3], x.shape[-3:]
    flat = x.reshape((-1, h, w, f))
    k = jnp.asarray(taps, dtype=x.dtype)
    dims = ("NHWC", "HWIO", "NHWC")
    for kernel in (k.reshape(-1, 1, 1, 1), k.reshape(1, -1, 1, 1)):
        flat = jax.lax.conv_general_dilated(
            flat,
            jnp.broadcast_to(kernel, kernel.shape[:3] + (f,)),
            window_strides=(1, 1),
            padding="VALID",
            dimension_numbers=dims,
            feature_group_count=f,
            precision=jax.lax.Precision.HIGHEST,
        )
    return flat.reshape(lead + flat.shape[1:])


@functools.partial(jax.jit, static_argnames=("data_range", "sigma", "k1", "k2"))
def _ssim_map_jit(x, y, data_range, sigma, k1, k2):
    """SSIM map of float images ``(..., H, W, C)``; see :func:`ssim_map`."""
    taps = gaussian_taps(sigma)
    c = x.shape[-1]
    stats = _blur_valid(jnp.concatenate([x, y, x * x, y * y, x * y], axis=-1), taps)
    mu_x, mu_y, m_xx, m_yy, m_xy = (stats[..., i * c : (i + 1) * c] for i in range(5))
    var_x = m_xx - mu_x * mu_x
    var_y = m_yy - mu_y * mu_y
    cov = m_xy - mu_x * mu_y
    c1, c2 = (k1 * data_range) ** 2, (k2 * data_range) ** 2
    num = (2.0 * mu_x * mu_y + c1) * (2.0 * cov + c2)
    den = (mu_x * mu_x + mu_y * mu_y + c1) * (var_x + var_y + c2)
    return num / den


def ssim_map(
    pred: ArrayLike,
    gt: ArrayLike,
    data_range: float = 1.0,
    *,
    sigma: float = 1.5,
    k1: float = 0.01,
    k2: float = 0.03,
) -> Float[Array, "... h w C"]:
    """Per-pixel SSIM, on the pixels whose Gaussian window lies inside the image.

    Args:
        pred: predicted image(s), ``(..., H, W, C)``.
        gt: reference image(s), same shape.
        data_range: the span of valid values.
        sigma: Gaussian window width; the window has ``2 r + 1`` taps with
            ``r = int(3.5 sigma + 0.5)`` (11 taps at 1.5).
        k1, k2: the stabilising constants of Wang et al.

    Returns:
        SSIM map ``(..., H - 2r, W - 2r, C)``: skimage's full map with its
        border of ``r`` pixels cropped.

    Raises:
        ValueError: if the shapes differ or an image is smaller than the window.
    """
    pred, gt = jnp.asarray(pred), jnp.asarray(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"ssim: shapes differ, {pred.shape} vs {gt.shape}")
    if pred.ndim < 3:
        raise ValueError(f"ssim: expected (..., H, W, C) images, got shape {pred.shape}")
    taps = gaussian_taps(sigma)
    if min(pred.shape[-3], pred.shape[-2]) < len(taps):
        raise ValueError(
            f"ssim: images {pred.shape[-3]}x{pred.shape[-2]} are smaller than "
            f"the {len(taps)}x{len(taps)} window"
        )
    dtype = jnp.result_type(float, pred.dtype, gt.dtype)
    return _ssim_map_jit(
        pred.astype(dtype), gt.astype(dtype), float(data_range), float(sigma), float(k1), float(k2)
    )


def ssim(
    pred: ArrayLike,
    gt: ArrayLike,
    data_range: float = 1.0,
    *,
    sigma: float = 1.5,
    k1: float = 0.01,
    k2: float = 0.03,
) -> Float[Array, "..."]:
    """Mean structural similarity (Wang et al. 2004), equal to skimage's.

    Matches ``structural_similarity(pred, gt, gaussian_weights=True,
    sigma=1.5, use_sample_covariance=False, data_range=data_range,
    channel_axis=-1)``: population covariances, Gaussian window, the map's
    border cropped, averaged over pixels and channels.

    Args:
        pred: predicted image(s), ``(..., H, W, C)`` with H, W >= 11.
        gt: reference image(s), same shape.
        data_range: the span of valid values.
        sigma, k1, k2: see :func:`ssim_map`.

    Returns:
        SSIM, shape ``(...)``: one value per image.
    """
    smap = ssim_map(pred, gt, data_range, sigma=sigma, k1=k1, k2=k2)
    return jnp.mean(smap, axis=(-3, -2, -1))


def masked_ssim(
    pred: ArrayLike,
    gt: ArrayLike,
    mask: ArrayLike,
    data_range: float = 1.0,
    background: float = 1.0,
) -> Float[Array, "..."]:
    """SSIM with the background replaced, the DTU convention of RegNeRF.

    Both images get ``img * m + background * (1 - m)`` with ``m`` the mask,
    then the plain SSIM of the whole composites is taken. RegNeRF's
    published evaluation (``rgb * mask + (1 - mask)``) composites on white,
    hence ``background=1.0``; pass ``background=0.0`` for the black-background
    variant some papers use.

    Args:
        pred: predicted image(s), ``(..., H, W, C)``.
        gt: reference image(s), same shape.
        mask: object mask ``(..., H, W)``, boolean or in [0, 1].
        data_range: the span of valid values.
        background: the value the background is set to in both images.

    Returns:
        SSIM, shape ``(...)``.
    """
    pred, gt = jnp.asarray(pred), jnp.asarray(gt)
    m = _channel_mask(mask, pred.shape).astype(jnp.result_type(float, pred.dtype))
    pred_fg = pred * m + background * (1.0 - m)
    gt_fg = gt * m + background * (1.0 - m)
    return ssim(pred_fg, gt_fg, data_range)

