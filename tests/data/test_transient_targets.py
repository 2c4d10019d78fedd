"""Training targets from transients: photon simulation, empty bins, MonoSDF-M priors, unseen cameras."""

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from frugal_jax import cameras
from frugal_jax.data.transient_targets import (
    empty_bins,
    finite_difference_normals,
    gamma_image,
    log_matched_depth,
    measured_transients,
)
from frugal_jax.render.transient import gaussian_kernel
from frugal_jax.train.unseen_poses import focus_point, sphere_cameras


def test_measured_transients_are_unbiased_at_the_photon_level():
    clean = np.random.default_rng(0).uniform(0, 1e-3, (50, 20, 16, 3)).astype(np.float32)
    noisy = np.stack([measured_transients(clean, 10.0, seed) for seed in range(20)])
    assert measured_transients(clean, 0.0, 0) is not None and np.array_equal(measured_transients(clean, 0.0, 0), clean)
    # the mean over seeds estimates the clean transient (Poisson / s is unbiased); relative error ~ 1/sqrt(200)
    assert noisy.mean(axis=0).sum() == pytest.approx(clean.sum(), rel=0.02)
    with pytest.raises(ValueError, match="photons"):
        measured_transients(clean, -1.0, 0)


def test_empty_bins_are_the_complement_of_dilated_signal():
    x = np.zeros((2, 30, 3))
    x[0, 10, 1] = 1.0
    x[1, 25, 0] = 2.0
    got = empty_bins(x, 3)
    ref = ~np.stack([binary_dilation(x[i].sum(-1) > 0, iterations=3) for i in range(2)])
    np.testing.assert_array_equal(got, ref)


def test_gamma_image():
    np.testing.assert_allclose(gamma_image(np.array([0.0, 0.5, 2.0]), 1.0), [0.0, 0.5 ** (1 / 2.2), 1.0])


def test_log_matched_depth_finds_the_pulse_of_a_plane():
    t0, bw, sigma, r = 5.0, 0.05, 3.0, 3.3
    k = (2 * r - t0) / bw  # 32: on a bin centre
    x = np.zeros((2, 64, 3))
    x[0, int(round(k))] = 1.0
    x[0] = np.apply_along_axis(lambda v: np.convolve(v, gaussian_kernel(sigma), mode="same"), 0, x[0])
    depth, mask = log_matched_depth(x, t0, bw, sigma)
    assert depth[0] == pytest.approx(r, abs=1e-6) and mask.tolist() == [True, False]


def test_finite_difference_normals_of_a_plane():
    H = W = 6
    K = cameras.intrinsics(8.0, 8.0, 3.0, 3.0)
    c2w = cameras.look_at([0.0, -4.0, 1.0], [0.0, 0.0, 0.0])
    o, d = cameras.pixel_rays(K, c2w, cameras.pixel_centers(H, W))
    n_true = np.array([0.0, -1.0, 0.0])  # the plane y = 0 seen from y < 0
    depth = (0.0 - o[..., 1]) / d[..., 1]
    normals, ok = finite_difference_normals(o + depth[..., None] * d, np.ones((H, W), bool), d)
    assert ok[1:-1, 1:-1].all() and not ok[0].any()
    np.testing.assert_allclose(normals[ok], np.broadcast_to(n_true, normals[ok].shape), atol=1e-5)


def test_focus_point_and_sphere_cameras():
    target = np.array([0.3, -0.2, 0.1])
    poses = cameras.sphere_poses(4, 3.0, target=target)
    np.testing.assert_allclose(focus_point(poses), target, atol=1e-4)
    unseen = sphere_cameras(poses, 8, seed=1)
    np.testing.assert_allclose(np.linalg.norm(unseen[:, :3, 3] - target, axis=-1), 3.0, rtol=1e-4)
    to_target = target - unseen[:, :3, 3]
    cos = np.sum(unseen[:, :3, 2] * to_target, -1) / np.linalg.norm(to_target, axis=-1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-4)  # every optical axis passes through the focus point
