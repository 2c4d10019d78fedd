"""Training targets from measured transients: photon level, common scale, empty bins, MonoSDF priors.

Scales. Transients stay in the renderer's physical units (``a cos / r^2`` per bin). A photon level
``ppp`` replaces the clean training transients by Poisson counts of ``s * transient`` (``s`` solved
by :func:`frugal_jax.data.photons.photon_scale`, mean photons per pixel over all pixels, no
background by default) divided by ``s``: an unbiased, noisy measurement in the same units.
Losses compare rendered and measured transients divided by one constant, the largest training
bin (TransientNeRF divides its data by the maximum), and images are the time-integrated
transients divided by the largest training pixel, gamma 2.2 (the integrated images the
image-only baselines see).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter1d

from ..render.transient import gaussian_kernel
from .photons import photon_scale

GAMMA = 2.2


def require_transients(scene) -> np.ndarray:
    """The scene's (N, H, W, T, C) transients, or a clear error for scenes without them."""
    tr = scene.meta.get("transients") if isinstance(scene.meta, dict) else None
    if tr is None:
        where = scene.path or scene.name
        raise ValueError(f"{where}: this method trains on lidar transients; give a transient scene "
                         f"(TransientNeRF's layout, or the built-in 'transient')")
    return np.asarray(tr, np.float32)


def measured_transients(clean, ppp: float, seed: int, background: float = 0.0) -> np.ndarray:
    """The training measurement: ``clean`` itself (ppp 0) or Poisson counts at ``ppp`` photons per
    pixel, minus the background (clipped at 0) and divided by the photon scale (float32, same units as clean)."""
    if ppp < 0:
        raise ValueError(f"photons must be >= 0 (0: clean transients), got {ppp}")
    if ppp == 0:
        return np.asarray(clean, np.float32)
    s = photon_scale(clean, ppp, background)
    counts = np.random.default_rng([seed, 11]).poisson(s * np.asarray(clean, np.float64) + background)
    return np.maximum((counts - background) / s, 0.0).astype(np.float32)


def gamma_image(integrated, scale: float) -> np.ndarray:
    """(..., C) integrated transients -> the gamma-2.2 image ``clip(x / scale, 0, 1)^(1/2.2)``."""
    return np.clip(np.asarray(integrated, np.float64) / scale, 0.0, 1.0) ** (1.0 / GAMMA)


def empty_bins(transients, margin: int) -> np.ndarray:
    """(..., T) bins at least ``margin`` bins away from any measured signal (summed over channels)."""
    signal = np.asarray(transients).sum(axis=-1) > 0
    if margin > 0:
        signal = maximum_filter1d(signal.astype(np.uint8), size=2 * margin + 1, axis=-1) > 0
    return ~signal


def pulse_margin(sigma_bins: float | None) -> int:
    """Bins a pulse spreads signal over on each side: ceil(4 sigma) (1 without a pulse)."""
    return int(np.ceil(4.0 * sigma_bins)) if sigma_bins else 1


def log_matched_depth(transients, t0: float, bin_width: float, sigma_bins: float | None):
    """MonoSDF-M's depth prior: per pixel, the bin where log(1 + transient) (summed over channels)
    correlated with the pulse peaks, as a ray distance ``(t0 + k bin_width) / 2``; and the mask of
    pixels with any signal. Returns depth (..., ) float32 and mask (..., ) bool."""
    h = np.log1p(np.maximum(np.asarray(transients, np.float64), 0.0)).sum(axis=-1)
    if sigma_bins:
        kernel = gaussian_kernel(sigma_bins)
        h = np.apply_along_axis(lambda x: np.convolve(x, kernel, mode="same"), -1, h)
    k = np.argmax(h, axis=-1)
    return ((t0 + k * bin_width) / 2.0).astype(np.float32), h.max(axis=-1) > 0


def finite_difference_normals(points, mask, directions):
    """Unit normals (H, W, 3) of back-projected points (H, W, 3) by central differences, facing the
    camera (against ``directions``); the mask shrinks to pixels whose four neighbours are valid."""
    p = np.asarray(points, np.float64)
    dx = np.zeros_like(p)
    dy = np.zeros_like(p)
    dx[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dy[1:-1] = p[2:] - p[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 0, n / np.maximum(norm, 1e-12), 0.0)
    n = np.where(np.sum(n * directions, axis=-1, keepdims=True) > 0, -n, n)
    ok = mask.copy()
    ok[:, 1:-1] &= mask[:, 2:] & mask[:, :-2]
    ok[1:-1] &= mask[2:] & mask[:-2]
    ok[[0, -1], :] = False
    ok[:, [0, -1]] = False
    return n.astype(np.float32), ok & (norm[..., 0] > 0)
