"""Visibility by ray casting against analytic oracles, ring dilation against a BFS."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy import sparse
from scipy.sparse import csgraph

from frugal_jax import cameras
from frugal_jax.mesh import cull_invisible, face_rings, visible_faces
from frugal_jax.mesh.visibility import points_seen
from frugal_jax.metrics.geometry import sample_surface


def subdivided_cube(times: int) -> trimesh.Trimesh:
    """Unit cube [-0.5, 0.5]^3, each side a regular grid of 2 * 4**times triangles."""
    mesh = trimesh.creation.box()
    for _ in range(times):
        mesh = mesh.subdivide()
    return mesh


def plus_x_faces(mesh) -> np.ndarray:
    return mesh.face_normals[:, 0] > 0.999


def axis_cameras():
    """Two cameras in the slab |y|, |z| < 0.5 in front of x = 0.5: they see the whole +x side, only it."""
    K = cameras.intrinsics(100.0, 100.0, 32.0, 32.0)  # the +x side spans pixels 12..52 from x = 3
    c2w = np.stack([cameras.look_at([3.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
                    cameras.look_at([3.0, 0.2, -0.1], [0.0, 0.2, -0.1])])
    return K, c2w


def hop_distances(mesh, sources) -> np.ndarray:
    """Fewest face-adjacency steps from any source face to every face (independent BFS)."""
    pairs = mesh.face_adjacency
    n = len(mesh.faces)
    graph = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return csgraph.shortest_path(graph, directed=False, unweighted=True, indices=sources).min(axis=0)


def faces_hit_on_plus_x(mesh, K, c2w, uv):
    """Oracle: intersect rays with the plane x = 0.5 analytically, find the containing triangle."""
    origins, dirs = cameras.pixel_rays(K, c2w, uv)
    t = (0.5 - origins[:, 0]) / dirs[:, 0]
    hits = (origins + t[:, None] * dirs)[:, 1:]
    assert np.all(np.abs(hits) < 0.5)
    ids = np.flatnonzero(plus_x_faces(mesh))
    tri = mesh.triangles[ids][:, :, 1:]  # (T, 3, 2) in the (y, z) plane
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    rel = hits[:, None, :] - a[None]
    l1 = (rel[..., 0] * (c - a)[None, :, 1] - rel[..., 1] * (c - a)[None, :, 0]) / det
    l2 = ((b - a)[None, :, 0] * rel[..., 1] - (b - a)[None, :, 1] * rel[..., 0]) / det
    bary = np.stack([1 - l1 - l2, l1, l2], axis=-1).min(axis=-1)  # (rays, T)
    best = bary.argmax(axis=1)
    assert bary.max(axis=1).min() > 1e-4  # no ray within float32 noise of an edge: the oracle is exact
    visible = np.zeros(len(mesh.faces), dtype=bool)
    visible[ids[best]] = True
    return visible


def test_cameras_on_plus_x_see_exactly_the_plus_x_side():
    mesh = subdivided_cube(3)
    K, c2w = axis_cameras()
    visible = visible_faces(mesh, K, c2w, 64, 64)
    assert plus_x_faces(mesh).sum() == 128
    np.testing.assert_array_equal(visible, plus_x_faces(mesh))
    per_camera_K = np.stack([K, K])
    np.testing.assert_array_equal(visible_faces(mesh, per_camera_K, c2w, 64, 64, batch_rays=1000), visible)


@pytest.mark.parametrize("supersample", [1, 2])
def test_narrow_camera_sees_the_faces_its_rays_reach(supersample):
    mesh = subdivided_cube(3)
    eye = np.array([3.0, 0.0123, -0.0217])
    c2w = cameras.look_at(eye, eye - [1.0, 0.0, 0.0])
    K = cameras.intrinsics(200.0, 200.0, 20.0, 20.0)  # +-0.25 around the axis on the +x side
    s = supersample
    rows, cols, i, j = np.meshgrid(np.arange(40), np.arange(40), np.arange(s), np.arange(s), indexing="ij")
    uv = np.stack([cols + (j + 0.5) / s, rows + (i + 0.5) / s], axis=-1).reshape(-1, 2)
    expected = faces_hit_on_plus_x(mesh, K, c2w, uv)
    visible = visible_faces(mesh, K[None], c2w[None], 40, 40, supersample=s)
    assert 0 < expected.sum() < 128
    np.testing.assert_array_equal(visible, expected)


def test_points_seen_of_a_sphere_and_an_occluded_one():
    """A camera at distance D on +x sees the points of the unit sphere with x > 1 / D (their
    normal faces it); a sphere of radius 0.5 at x = -3 lies in the unit sphere's shadow."""
    sphere = trimesh.creation.icosphere(subdivisions=6)
    hidden = trimesh.creation.icosphere(subdivisions=3, radius=0.5).apply_translation([-3.0, 0.0, 0.0])
    scene = trimesh.util.concatenate([sphere, hidden])
    D = 4.0
    c2w = cameras.look_at([D, 0.0, 0.0], [0.0, 0.0, 0.0])
    K = cameras.intrinsics(50.0, 50.0, 32.0, 32.0)  # the unit sphere spans pixels 19..45
    points = sample_surface(sphere, 20000, seed=0)
    seen = points_seen(scene, points, K, c2w[None], 64, 64)
    clear = np.abs(points[:, 0] - 1 / D) > 0.01  # the faceting moves the rim by under 1e-3
    np.testing.assert_array_equal(seen[clear], (points[:, 0] > 1 / D)[clear])
    assert not points_seen(scene, sample_surface(hidden, 2000, seed=1), K, c2w[None], 64, 64).any()
    # a narrow image: only the points projecting inside it (|y|, |z| < 0.6 (D - x) / 5) are seen
    narrow = cameras.intrinsics(50.0, 50.0, 6.0, 6.0)
    uv, _ = cameras.project(points, narrow, c2w)
    inside = np.all((uv >= 0) & (uv < 12), axis=-1)
    margin = np.min(np.abs(np.concatenate([uv, 12 - uv], axis=-1)), axis=-1) > 1e-6
    np.testing.assert_array_equal(points_seen(scene, points, narrow, c2w[None], 12, 12)[clear & margin],
                                  ((points[:, 0] > 1 / D) & inside)[clear & margin])
    with pytest.raises(ValueError, match=r"\(P, 3\)"):
        points_seen(scene, points[:, :2], K, c2w[None], 64, 64)


def test_rings_grow_by_one_hop_per_step():
    mesh = subdivided_cube(2)
    for sources in ([5], [0, 77, 150]):
        selected = np.zeros(len(mesh.faces), dtype=bool)
        selected[sources] = True
        hops = hop_distances(mesh, sources)
        for rings in range(5):
            np.testing.assert_array_equal(face_rings(mesh, selected, rings), hops <= rings)
    assert face_rings(mesh, selected, 100).all()


def test_rings_zero_returns_a_copy():
    mesh = subdivided_cube(1)
    selected = np.zeros(len(mesh.faces), dtype=bool)
    selected[3] = True
    out = face_rings(mesh, selected, 0)
    np.testing.assert_array_equal(out, selected)
    out[0] = True
    assert not selected[0]


def test_rings_bad_input():
    mesh = subdivided_cube(1)
    with pytest.raises(ValueError, match="bool array"):
        face_rings(mesh, np.zeros(3, dtype=bool), 1)
    with pytest.raises(ValueError, match="rings"):
        face_rings(mesh, np.zeros(len(mesh.faces), dtype=bool), -1)


def test_cull_invisible_keeps_seen_side_and_its_rings():
    mesh = subdivided_cube(3)
    K, c2w = axis_cameras()
    side = cull_invisible(mesh, K, c2w, 64, 64, rings=0)
    assert len(side.faces) == 128 and len(side.vertices) == 81
    np.testing.assert_allclose(side.vertices[:, 0], 0.5)
    expected_one_ring = face_rings(mesh, plus_x_faces(mesh), 1)
    grown = cull_invisible(mesh, K, c2w, 64, 64, rings=1)
    assert len(grown.faces) == expected_one_ring.sum() > 128
    np.testing.assert_allclose(np.sort(grown.area_faces), np.sort(mesh.area_faces[expected_one_ring]))
    assert len(grown.vertices) == len(np.unique(grown.faces))


def test_cull_invisible_refuses_when_nothing_is_seen():
    mesh = subdivided_cube(1)
    K, _ = axis_cameras()
    away = cameras.look_at([3.0, 0.0, 0.0], [6.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="no face"):
        cull_invisible(mesh, K, away, 32, 32)
