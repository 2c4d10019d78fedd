"""Surface sampling and Chamfer distance against brute force and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.integrate import quad
from scipy.spatial.distance import cdist

from frugal_jax.mesh.visibility import keep_faces
from frugal_jax.metrics.geometry import (chamfer_distance, chamfer_distance_points, chamfer_distances,
                                         chamfer_scores, directional_distances, resampling_floor,
                                         sample_surface)


def test_chamfer_points_matches_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(57, 3)), rng.normal(size=(83, 3)) + 0.3
    d = cdist(a, b)
    expected = 0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean())
    assert abs(chamfer_distance_points(a, b) - expected) < 1e-9
    assert chamfer_distance_points(a, a) == 0.0
    assert chamfer_distance_points(a, b) == pytest.approx(chamfer_distance_points(b, a), abs=1e-12)
    squared = (d.min(axis=1) ** 2).mean() + (d.min(axis=0) ** 2).mean()  # Transientangelo's code's form
    assert abs(chamfer_distance_points(a, b, squared=True) - squared) < 1e-9


def test_chamfer_points_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        chamfer_distance_points(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="non-empty"):
        chamfer_distance_points(np.zeros((0, 3)), np.zeros((4, 3)))


def test_sample_surface_is_deterministic_and_on_the_surface():
    mesh = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    p = sample_surface(mesh, 4000, seed=5)
    np.testing.assert_array_equal(p, sample_surface(mesh, 4000, seed=5))
    assert not np.array_equal(p, sample_surface(mesh, 4000, seed=6))
    half = np.array([0.5, 1.0, 1.5])
    on_side = np.isclose(np.abs(p), half, atol=1e-9)
    assert p.shape == (4000, 3) and np.all(np.abs(p) <= half + 1e-9) and np.all(on_side.sum(axis=1) >= 1)
    # area weighting: the 2x3 sides (area 6 each of 22 total) receive 12/22 of the points
    assert on_side[:, 0].mean() == pytest.approx(12 / 22, abs=0.03)


def test_identical_meshes_have_zero_chamfer():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    assert chamfer_distance(mesh, mesh.copy(), n_points=2000) == 0.0
    rotated = mesh.copy().apply_transform(trimesh.transformations.rotation_matrix(0.3, [0, 0, 1]))
    # only sampling noise is left: nearest-neighbour distance between independent uniform points
    # of density lam on a surface is 1 / (2 sqrt(lam)); here the sphere has radius 5 (extent 10)
    lam = 20000 / (4 * np.pi * 5.0**2)
    assert chamfer_distance(rotated, mesh, n_points=20000) == pytest.approx(0.5 / np.sqrt(lam), rel=0.05)


def test_concentric_spheres_closed_form_and_reference_scaling():
    ref = trimesh.creation.icosphere(subdivisions=4)  # radius 1, largest extent 2
    pred = ref.copy().apply_scale(2.0)
    # scaled so the reference spans 10: radii 5 and 10, every nearest distance is about 5
    assert chamfer_distance(pred, ref, n_points=4000) == pytest.approx(5.0, rel=0.01)
    assert chamfer_distance(pred, ref, n_points=4000, squared=True) == pytest.approx(2 * 5.0**2, rel=0.02)
    assert chamfer_distance(pred, ref, n_points=4000, ref_extent=None) == pytest.approx(1.0, rel=0.01)
    assert chamfer_distance(pred, ref, n_points=4000, ref_extent=1.0) == pytest.approx(0.5, rel=0.01)
    # the scale follows the reference: swapping roles makes the (radius 2) reference span 10
    assert chamfer_distance(ref, pred, n_points=4000) == pytest.approx(2.5, rel=0.01)
    # invariant to a common scale of both meshes
    big_ref, big_pred = ref.copy().apply_scale(7.0), pred.copy().apply_scale(7.0)
    assert chamfer_distance(big_pred, big_ref, n_points=2000) == pytest.approx(
        chamfer_distance(pred, ref, n_points=2000), rel=1e-9)


def test_chamfer_distance_bad_input():
    mesh = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ValueError, match="ref_extent"):
        chamfer_distance(mesh, mesh, n_points=10, ref_extent=0.0)
    with pytest.raises(TypeError, match="pred_mesh"):
        chamfer_distance(np.zeros((3, 3)), mesh)


def test_resampling_floor_matches_the_poisson_nearest_neighbour_law():
    # independent uniform points of density lam on a surface: mean nearest distance 1 / (2 sqrt(lam)),
    # mean squared nearest distance 1 / (pi lam); radius 5 at extent 10
    sphere = trimesh.creation.icosphere(subdivisions=5)
    lam = 20000 / sphere.apply_scale(5.0).area
    plain, squared = resampling_floor(sphere, n_points=20000)
    assert plain == pytest.approx(0.5 / np.sqrt(lam), rel=0.05)
    assert squared == pytest.approx(2 / (np.pi * lam), rel=0.08)
    assert resampling_floor(sphere, n_points=20000, seeds=(3, 3)) == (0.0, 0.0)


def test_chamfer_scores_split_a_hemisphere_by_visibility():
    """Reference: a sphere of radius R; seen: its upper half; prediction: exactly the seen half.
    A point of the lower half at polar angle theta is nearest to the equator at its azimuth,
    at chord 2 R sin((theta - pi / 2) / 2)."""
    sphere = trimesh.creation.icosphere(subdivisions=5)  # R = 1
    upper = keep_faces(sphere, sphere.triangles_center[:, 2] > 0)
    split = chamfer_scores(upper, sphere, lambda p: p[:, 2] > 0, n_points=40000, ref_extent=None)
    expected_unseen = quad(lambda t: 2 * np.sin((t - np.pi / 2) / 2) * np.sin(t), np.pi / 2, np.pi)[0]
    assert split["seen_fraction"] == pytest.approx(0.5, abs=0.01)
    assert split["completeness_unseen"] == pytest.approx(expected_unseen, rel=0.02)
    # on the seen half only the resampling noise remains (at most that of independent points,
    # density 2 lam on the half; the two samplings share their seed)
    lam = 40000 / sphere.area
    assert split["completeness_seen"] < 1.1 * 0.5 / np.sqrt(2 * lam)
    # the two parts average to the reference-to-prediction direction over the same points
    ref_to_pred = directional_distances(sample_surface(upper, 40000), sample_surface(sphere, 40000))[1]
    parts = split["seen_fraction"] * split["completeness_seen"] + (1 - split["seen_fraction"]) * split[
        "completeness_unseen"]
    assert parts == pytest.approx(ref_to_pred, rel=1e-12)
    assert (split["chamfer"], split["chamfer_squared"]) == chamfer_distances(upper, sphere, 40000, ref_extent=None)
    every = chamfer_scores(sphere, sphere, lambda p: np.ones(len(p), bool), n_points=1000)
    assert every["seen_fraction"] == 1.0 and every["completeness_unseen"] is None
    with pytest.raises(ValueError, match="one bool per point"):
        chamfer_scores(upper, sphere, lambda p: p[:-1, 2] > 0)
