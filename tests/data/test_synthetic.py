"""Exact procedural scenes: intersections vs closed forms, renders vs the GT mesh, writers' formats."""

from __future__ import annotations

import json

import numpy as np
import pytest

from frugal_jax import cameras
from frugal_jax.data.synthetic import (
    Box,
    Plane,
    Rectangle,
    Sphere,
    Torus,
    make_scene,
    object_spec,
    random_rotation,
    render_views,
    sample_texture,
    scene_mesh,
    Texture,
    write_scene,
)
from frugal_jax.data.synthetic.mesh import torus_mesh
from frugal_jax.data.synthetic.textures import value_noise


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rays_at(rng, target, spread, n, dist=5.0):
    """n unit rays from a sphere of radius ``dist`` around target, aimed at target + N(0, spread)."""
    o = target + dist * _unit(rng.normal(size=(n, 3)))
    aim = target + spread * rng.normal(size=(n, 3))
    return o, _unit(aim - o)


def _min_sdf_before(shape, o, d, t_end, steps=1000):
    """(n,) minimum SDF on a dense sampling of each ray over [0, t_end)."""
    s = np.linspace(0.0, 1.0, steps, endpoint=False)[None, :, None]
    pts = o[:, None] + s * t_end[:, None, None] * d[:, None]
    return shape.sdf(pts).min(axis=1)


# ----------------------------------------------------------------------------------- primitives


def test_sphere_closed_form():
    rng = np.random.default_rng(0)
    sph = Sphere(center=[0.3, -0.2, 0.5], radius=0.7)
    o = sph.center + 4.0 * _unit(rng.normal(size=(50, 3)))
    hit = sph.intersect(o, _unit(sph.center - o))
    np.testing.assert_allclose(hit.t, 4.0 - 0.7, rtol=0, atol=1e-12)
    o, d = _rays_at(rng, sph.center, 0.6, 2000)
    hit = sph.intersect(o, d)
    ok = np.isfinite(hit.t)
    assert 0.2 < ok.mean() < 1.0
    p = o + hit.t[:, None] * d
    assert np.max(np.abs(np.linalg.norm(p[ok] - sph.center, axis=-1) - 0.7)) < 1e-9
    np.testing.assert_allclose(hit.normal[ok], (p[ok] - sph.center) / 0.7, atol=1e-9)
    # misses: the closed-form discriminant is negative
    oc = o[~ok] - sph.center
    b = np.sum(oc * d[~ok], -1)
    assert np.all(b * b - (np.sum(oc * oc, -1) - 0.49) < 0)
    # a ray starting inside exits at r - |o - c| along the radius
    inside = sph.intersect(sph.center[None] + [[0.1, 0, 0]], np.array([[1.0, 0, 0]]))
    np.testing.assert_allclose(inside.t, [0.6], atol=1e-12)


def test_box_closed_form():
    rng = np.random.default_rng(1)
    R = random_rotation(rng)
    box = Box(center=[0.1, 0.2, -0.3], half=[0.3, 0.5, 0.2], rotation=R)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n_out = sign * R[:, axis]
            o = box.center + 3.0 * n_out
            hit = box.intersect(o[None], -n_out[None])
            np.testing.assert_allclose(hit.t, [3.0 - box.half[axis]], atol=1e-12)
            np.testing.assert_allclose(hit.normal[0], n_out, atol=1e-12)
    o, d = _rays_at(rng, box.center, 0.5, 1000)
    hit = box.intersect(o, d)
    ok = np.isfinite(hit.t)
    assert 0.2 < ok.mean() < 1.0
    p = o + hit.t[:, None] * d
    assert np.max(np.abs(box.sdf(p[ok]))) < 1e-9
    # normal = the analytic gradient of the SDF just outside the face
    eps_p = p[ok] + 1e-7 * hit.normal[ok]
    grad = np.stack([(box.sdf(eps_p + h) - box.sdf(eps_p - h)) / 2e-8 for h in 1e-8 * np.eye(3)], -1)
    np.testing.assert_allclose(hit.normal[ok], grad, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(hit.normal[ok], axis=-1), 1.0, atol=1e-12)
    assert np.all((hit.uv[ok] >= 0) & (hit.uv[ok] <= 1))
    # first hit: nothing of the box lies before t; misses never enter it
    t_end = np.where(ok, hit.t, 10.0)
    assert np.all(_min_sdf_before(box, o, d, t_end) > -1e-12)


def test_plane_and_rectangle():
    rng = np.random.default_rng(2)
    R = random_rotation(rng)
    c = np.array([0.2, 0.1, 1.0])
    o, d = _rays_at(rng, c, 0.4, 500)
    n = R[:, 2]
    t_closed = np.sum((c - o) * n, -1) / np.sum(d * n, -1)
    plane = Plane(center=c, rotation=R).intersect(o, d)
    front = t_closed > 0
    np.testing.assert_allclose(plane.t[front], t_closed[front], rtol=1e-12)
    assert np.all(np.isinf(plane.t[~front]))
    assert np.all(np.sum(plane.normal[front] * d[front], -1) < 0)  # two-sided: faces the ray
    rect = Rectangle(center=c, half=[0.4, 0.7], rotation=R)
    hit = rect.intersect(o, d)
    p = o + t_closed[:, None] * d
    local = (p - c) @ R
    inside = front & (np.abs(local[:, 0]) <= 0.4) & (np.abs(local[:, 1]) <= 0.7)
    assert 0.1 < inside.mean() < 0.9
    np.testing.assert_array_equal(np.isfinite(hit.t), inside)
    np.testing.assert_allclose(hit.uv[inside], 0.5 * (local[inside, :2] / [0.4, 0.7] + 1), atol=1e-12)


def _quartic_first_root(tor, o, d):
    """Smallest positive real root of the torus quartic along a ray, by np.roots (the oracle)."""
    ol = (o - tor.center) @ tor.rotation
    dl = d @ tor.rotation
    P = np.polynomial.Polynomial
    px, py, pz = (P([ol[k], dl[k]]) for k in range(3))
    s = px * px + py * py + pz * pz + tor.major ** 2 - tor.minor ** 2
    f = s * s - 4.0 * tor.major ** 2 * (px * px + py * py)
    r = f.roots()
    real = r[(np.abs(r.imag) < 1e-7) & (r.real > 0)].real
    return real.min() if real.size else np.inf


def test_torus_closed_form():
    R_major, r_minor = 0.5, 0.15
    tor = Torus(center=[0.0, 0.0, 0.0], major=R_major, minor=r_minor)
    o = np.array([[-5.0, 0.0, 0.0], [R_major, 0.0, 5.0], [0.0, 0.0, 5.0]])
    d = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    hit = tor.intersect(o, d)
    np.testing.assert_allclose(hit.t[:2], [5.0 - R_major - r_minor, 5.0 - r_minor], atol=1e-12)
    assert np.isinf(hit.t[2])  # straight through the hole
    np.testing.assert_allclose(hit.normal[:2], [[-1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_torus_random_rays_vs_quartic():
    rng = np.random.default_rng(3)
    tor = Torus(center=[0.2, -0.1, 0.3], major=0.45, minor=0.12, rotation=random_rotation(rng))
    o, d = _rays_at(rng, tor.center, 0.45, 3000)
    hit = tor.intersect(o, d)
    ok = np.isfinite(hit.t)
    assert 0.1 < ok.mean() < 0.9
    p = o + hit.t[:, None] * d
    assert np.max(np.abs(tor.sdf(p[ok]))) < 1e-9
    assert np.max(np.abs(tor.implicit(p[ok]))) < 1e-9
    # normal = normalised gradient of the quartic, 4 s p - 8 R^2 (x, y, 0), in the local frame
    pl = (p[ok] - tor.center) @ tor.rotation
    s = np.sum(pl * pl, -1, keepdims=True) + tor.major ** 2 - tor.minor ** 2
    g = 4.0 * s * pl - 8.0 * tor.major ** 2 * pl * [1.0, 1.0, 0.0]
    np.testing.assert_allclose(hit.normal[ok], _unit(g) @ tor.rotation.T, atol=1e-9)
    # first hit against the quartic's smallest positive root
    for i in np.nonzero(ok)[0][:40]:
        np.testing.assert_allclose(hit.t[i], _quartic_first_root(tor, o[i], d[i]), atol=1e-7)
    # nothing before the hit; misses graze the tube by less than the bracketing step's sag
    t_end = np.where(ok, hit.t, 10.0)
    h = 2 * (tor.major + tor.minor) / tor.max_steps
    min_sdf = _min_sdf_before(tor, o, d, t_end)
    assert np.all(min_sdf[ok] > -1e-9)
    assert np.all(min_sdf[~ok] > -h * h / tor.minor)


# ----------------------------------------------------------------------------------- textures / mesh


def test_textures_periodic_and_bounded():
    uv = np.random.default_rng(4).random((500, 2))
    n0 = value_noise(uv, 5, 3, seed=7)
    np.testing.assert_allclose(n0, value_noise(uv + [1.0, 2.0], 5, 3, seed=7), atol=1e-12)
    assert n0.min() >= 0 and n0.max() <= 1
    c = np.array([[0.1, 0.2, 0.3], [0.8, 0.7, 0.6]])
    for tex in (Texture("checker", c, (4, 2)), Texture("stripes", c, (3, 1)), Texture("noise", c, (2, 1), seed=3),
                Texture("image", c, (1, 1), image="astronaut", texels=24), Texture("image", c, (1, 1), image="brick")):
        a = sample_texture(tex, uv)
        assert a.shape == (500, 3) and a.min() >= 0 and a.max() <= 1


def test_meshes_match_primitives():
    tor = Torus(center=[0.1, 0, 0], major=0.5, minor=0.15, rotation=random_rotation(np.random.default_rng(5)))
    m = torus_mesh(tor)
    assert m.is_watertight
    np.testing.assert_allclose(m.volume, 2 * np.pi ** 2 * 0.5 * 0.15 ** 2, rtol=5e-3)
    assert np.max(np.abs(tor.sdf(m.vertices))) < 1e-12
    spec = object_spec(0)
    mesh = scene_mesh(spec)
    d = np.min(np.stack([np.abs(s.sdf(mesh.vertices)) for s in spec.shapes]), axis=0)
    assert np.max(d) < 1e-12


# ----------------------------------------------------------------------------------- renders


def _mesh_raycast(mesh, o, d):
    """(n,) first-hit distance of rays on a triangle mesh (Moller-Trumbore, brute force), inf on a miss."""
    tri = np.asarray(mesh.triangles)
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = np.full(len(o), np.inf)
    for i in range(len(o)):
        pv = np.cross(d[i], e2)
        det = np.sum(e1 * pv, -1)
        ok = np.abs(det) > 1e-14
        inv = 1.0 / np.where(ok, det, 1.0)
        tv = o[i] - v0
        u = np.sum(tv * pv, -1) * inv
        qv = np.cross(tv, e1)
        v = np.sum(d[i] * qv, -1) * inv
        t = np.sum(e2 * qv, -1) * inv
        good = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        if good.any():
            out[i] = t[good].min()
    return out


@pytest.fixture(scope="module")
def tiny_object():
    return make_scene("object", width=20, height=16, views=3, test_views=2, seed=0)


@pytest.fixture(scope="module")
def tiny_forward():
    return make_scene("forward", width=16, height=12, views=10, seed=0)


def test_object_scene_contract(tiny_object):
    s = tiny_object
    assert s.images.shape == (5, 16, 20, 3) and s.images.dtype == np.float32
    assert s.intrinsics.shape == (5, 3, 3) and s.c2w.shape == (5, 4, 4)
    np.testing.assert_array_equal(s.train_ids, [0, 1, 2])
    np.testing.assert_array_equal(s.test_ids, [3, 4])
    np.testing.assert_array_equal(s.val_ids, [3, 4])
    np.testing.assert_allclose(s.background, 1.0)
    assert (s.near, s.far) == (2.0, 6.0) and s.fmt == "synthetic" and not s.ndc
    np.testing.assert_allclose(s.bbox, [[-1.5] * 3, [1.5] * 3])
    np.testing.assert_allclose(np.linalg.norm(s.c2w[:, :3, 3], axis=-1), 4.0, atol=1e-12)
    np.testing.assert_allclose(2 * np.arctan(10 / s.intrinsics[0, 0, 0]), 0.6911, atol=1e-12)
    assert 0 < s.masks.mean() < 1 and s.masks.min() >= 0 and s.masks.max() <= 1
    assert s.images.min() >= 0 and s.images.max() <= 1
    for sh in s.meta["spec"].shapes:  # the content stays well inside the box
        c, r = sh.bounding_sphere()
        assert np.linalg.norm(c) + r <= 1.2 + 1e-9
    # pixels the alpha says are empty show the white background
    np.testing.assert_allclose(s.images[s.masks == 0], 1.0)
    n = s.meta["normals"][s.depth > 0]
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-6)
    assert np.all(s.meta["normals"][s.depth == 0] == 0)


def test_depth_z_is_depth_times_cosine(tiny_object):
    s = tiny_object
    for i in range(s.n_views):
        _, d = s.rays(i)
        np.testing.assert_allclose(s.meta["depth_z"][i], s.depth[i] * (d @ s.c2w[i][:3, 2]), rtol=1e-6, atol=1e-6)


def test_render_matches_gt_mesh():
    spec = object_spec(1)
    mesh = scene_mesh(spec)
    K, c2w = cameras.intrinsics(30.0, 30.0, 12.0, 12.0), cameras.sphere_poses(2, 4.0)
    out = render_views(spec, K, c2w, 24, 24, supersample=1)
    for i in range(2):
        o, d = cameras.pixel_rays(K, c2w[i], cameras.pixel_centers(24, 24))
        t_mesh = _mesh_raycast(mesh, o.reshape(-1, 3), d.reshape(-1, 3)).reshape(24, 24)
        both = out["mask"][i] & np.isfinite(t_mesh)
        assert np.mean(out["mask"][i] == np.isfinite(t_mesh)) > 0.97
        cos = np.abs(np.sum(out["normals"][i] * d, -1))
        sel = both & (cos > 0.3)
        assert sel.sum() > 30
        # tessellation sag is ~1e-3 of a radius; dividing by the incidence cosine bounds the depth error
        np.testing.assert_allclose(out["depth"][i][sel], t_mesh[sel], atol=2e-3 / 0.3)
        assert np.median(np.abs(out["depth"][i][sel] - t_mesh[sel])) < 5e-4


def test_supersampling_alpha():
    spec = object_spec(2)
    K, c2w = cameras.intrinsics(30.0, 30.0, 12.0, 12.0), cameras.sphere_poses(1, 4.0)
    one = render_views(spec, K, c2w, 24, 24, supersample=1)
    np.testing.assert_array_equal(one["alpha"], one["mask"].astype(float))
    three = render_views(spec, K, c2w, 24, 24, supersample=3)
    np.testing.assert_array_equal(three["depth"], one["depth"])  # odd k reuses the centre ray
    frac = three["alpha"][(three["alpha"] > 0) & (three["alpha"] < 1)]
    assert frac.size > 0
    np.testing.assert_allclose(frac * 9, np.round(frac * 9), atol=1e-12)


def test_seed_reproducible_and_varies(tiny_object):
    again = make_scene("object", width=20, height=16, views=3, test_views=2, seed=0)
    np.testing.assert_array_equal(again.images, tiny_object.images)
    np.testing.assert_array_equal(again.depth, tiny_object.depth)
    other = make_scene("object", width=20, height=16, views=3, test_views=2, seed=1)
    c0 = np.stack([s.center for s in tiny_object.meta["spec"].shapes])
    c1 = np.stack([s.center for s in other.meta["spec"].shapes])
    assert np.abs(c0 - c1).max() > 0.05
    assert np.abs(other.images - tiny_object.images).mean() > 0.01


def test_forward_scene_contract(tiny_forward):
    s = tiny_forward
    assert s.images.shape == (10, 12, 16, 3) and s.background is None and s.ndc
    np.testing.assert_array_equal(s.test_ids, [0, 8])
    np.testing.assert_array_equal(s.train_ids, [1, 2, 3, 4, 5, 6, 7, 9])
    np.testing.assert_allclose(s.masks, 1.0)
    assert np.all(s.depth > 0)
    z = s.meta["depth_z"]
    assert 1.5 < s.near < z.min() and z.max() < 8.5 and s.far >= s.depth.max()
    np.testing.assert_allclose(s.c2w[:, :3, 2] @ [0, 0, 1], 1.0, atol=1e-3)  # all facing +z
    for i in range(s.n_views):
        o, d = s.rays(i)
        p = o + s.depth[i][..., None] * d
        assert np.all((p >= s.bbox[0]) & (p <= s.bbox[1]))


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown synthetic scene"):
        make_scene("lego")
    with pytest.raises(ValueError, match="supersample"):
        make_scene("object", supersample=0)


# ----------------------------------------------------------------------------------- writers


def test_write_blender_roundtrip(tiny_object, tmp_path):
    import imageio.v3 as iio
    import OpenEXR

    s = tiny_object
    out = write_scene(s, "blender", tmp_path / "bl")
    for split, ids in (("train", s.train_ids), ("val", s.val_ids), ("test", s.test_ids)):
        doc = json.loads((out / f"transforms_{split}.json").read_text())
        np.testing.assert_allclose(doc["camera_angle_x"], 0.6911, atol=1e-12)
        assert [f["file_path"] for f in doc["frames"]] == [f"./{split}/r_{j}" for j in range(len(ids))]
        for j, (frame, i) in enumerate(zip(doc["frames"], ids)):
            np.testing.assert_allclose(cameras.opengl_to_opencv(np.array(frame["transform_matrix"])), s.c2w[i],
                                       atol=1e-15)
            rgba = iio.imread(out / split / f"r_{j}.png")
            assert rgba.shape == (16, 20, 4) and rgba.dtype == np.uint8
            a = rgba[..., 3:] / 255.0
            np.testing.assert_allclose(rgba[..., :3] / 255.0 * a + (1 - a), s.images[i], atol=1.5 / 255)
            depth = OpenEXR.File(str(out / split / f"r_{j}_depth.exr")).channels()["Y"].pixels
            assert depth.dtype == np.float32
            np.testing.assert_array_equal(depth, s.depth[i])
            assert (out / split / f"r_{j}_normal.exr").exists()


def test_write_blender_refuses_unequal_focals(tiny_object, tmp_path):
    import dataclasses

    K = tiny_object.intrinsics.copy()
    K[:, 1, 1] *= 1.1
    with pytest.raises(ValueError, match="fx == fy"):
        write_scene(dataclasses.replace(tiny_object, intrinsics=K), "blender", tmp_path / "x")


def test_write_llff(tiny_forward, tmp_path):
    import imageio.v3 as iio

    s = tiny_forward
    out = write_scene(s, "llff", tmp_path / "ll")
    pb = np.load(out / "poses_bounds.npy")
    assert pb.shape == (10, 17) and pb.dtype == np.float64
    p = pb[:, :15].reshape(-1, 3, 5)
    np.testing.assert_allclose(p[:, :, 4], np.tile([12, 16, s.intrinsics[0, 0, 0]], (10, 1)))
    gl = np.concatenate([p[:, :, 1:2], -p[:, :, 0:1], p[:, :, 2:4]], axis=-1)  # the loaders' reorder
    np.testing.assert_allclose(cameras.opengl_to_opencv(cameras.to_homogeneous(gl)), s.c2w, atol=1e-15)
    z = s.meta["depth_z"].reshape(10, -1)
    np.testing.assert_allclose(pb[:, 15], z.min(1), rtol=1e-6)
    np.testing.assert_allclose(pb[:, 16], z.max(1), rtol=1e-6)
    full = iio.imread(out / "images" / "image000.png")
    small = iio.imread(out / "images_4" / "image009.png")
    assert full.shape == (12, 16, 3) and small.shape == (3, 4, 3) and full.dtype == np.uint8
    expect = s.images[9].reshape(3, 4, 4, 4, 3).mean((1, 3))
    np.testing.assert_allclose(small / 255.0, expect, atol=0.5 / 255 + 1e-6)
    with pytest.raises(ValueError, match="divisible by 4"):
        write_scene(make_scene("forward", width=10, height=8, views=2), "llff", tmp_path / "bad")


def test_write_dtu(tiny_object, tmp_path):
    import imageio.v3 as iio

    s = tiny_object
    out = write_scene(s, "dtu", tmp_path / "dtu")
    cams = np.load(out / "cameras.npz")
    mesh = s.meta["mesh"]
    X = np.asarray(mesh.vertices[::50])
    for i in range(s.n_views):
        P = cams[f"world_mat_{i}"]
        assert P.shape == (4, 4)
        np.testing.assert_allclose(P[3], [0, 0, 0, 1])
        x = (P @ np.c_[X, np.ones(len(X))].T).T
        uv, z = cameras.project(X, s.intrinsics[i], s.c2w[i])
        np.testing.assert_allclose(x[:, :2] / x[:, 2:3], uv, atol=1e-9)
        np.testing.assert_allclose(x[:, 2], z, atol=1e-12)
        S = cams[f"scale_mat_{i}"]
        inside = (np.linalg.inv(S) @ np.c_[mesh.vertices, np.ones(len(mesh.vertices))].T).T[:, :3]
        assert np.linalg.norm(inside, axis=-1).max() < 1.0
        np.testing.assert_allclose(S[:3, :3], S[0, 0] * np.eye(3))
    img = iio.imread(out / "image" / "000000.png")
    mask = iio.imread(out / "mask" / "000.png")
    assert img.shape == (16, 20, 3) and mask.shape == (16, 20)
    assert set(np.unique(mask)) <= {0, 255}
    np.testing.assert_allclose(img / 255.0, s.images[0] - (1 - s.masks[0][..., None]), atol=1 / 255)
