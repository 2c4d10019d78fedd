"""The static split's colour test binned by object / background contrast, on hand-made pixels."""

import numpy as np

from frugal_jax.metrics.split import CONTRAST_EDGES, absent_by_contrast


def _pixels(red):
    """(1, N, 3) images whose red channel is ``red``."""
    img = np.zeros((1, len(red), 3))
    img[0, :, 0] = red
    return img


def test_bins_count_and_score_the_shown_pixels_by_hand():
    static_gt = _pixels([0.0] * 7)
    full_gt = _pixels([0.05, 0.15, 0.25, 0.4, 0.8, 0.9, 0.6])  # contrast = red
    full = full_gt.copy()
    full[0, 6] = static_gt[0, 6]  # the full render misses the object there: not counted
    mask = np.ones((1, 7), bool)
    mask[0, 5] = False  # no moving object there: not counted
    # nearer the object than the static colour where red > contrast / 2
    static = _pixels([0.03, 0.0, 0.2, 0.1, 0.39, 0.9, 0.6])
    out = absent_by_contrast(static, full, static_gt, full_gt, mask)
    assert list(out) == [float(e) for e in CONTRAST_EDGES]
    assert {lo: b["pixels"] for lo, b in out.items()} == {0.0: 1, 0.1: 1, 0.2: 1, 0.3: 1, 0.5: 1}
    assert {lo: b["absent"] for lo, b in out.items()} == {0.0: 0.0, 0.1: 1.0, 0.2: 0.0, 0.3: 1.0, 0.5: 1.0}


def test_a_render_within_half_the_contrast_always_passes():
    rng = np.random.default_rng(0)
    static_gt = rng.uniform(0, 1, (2, 30, 30, 3))
    full_gt = rng.uniform(0, 1, (2, 30, 30, 3))
    contrast = np.linalg.norm(full_gt - static_gt, axis=-1)
    noise = rng.normal(size=static_gt.shape)
    noise *= (0.499 * contrast / np.linalg.norm(noise, axis=-1))[..., None]  # |error| < contrast / 2
    mask = rng.uniform(size=(2, 30, 30)) < 0.5
    out = absent_by_contrast(static_gt + noise, full_gt, static_gt, full_gt, mask, edges=(0.0, 0.5))
    assert sum(b["pixels"] for b in out.values()) == mask.sum()
    assert all(b["absent"] == 1.0 for b in out.values())
    left_in = absent_by_contrast(full_gt - noise, full_gt, static_gt, full_gt, mask, edges=(0.0, 0.5))
    assert all(b["absent"] == 0.0 for b in left_in.values())  # the object within the same error: always fails
    empty = absent_by_contrast(static_gt, full_gt, static_gt, full_gt, np.zeros_like(mask))
    assert all(b == {"absent": None, "pixels": 0} for b in empty.values())
