"""Cross-scale geometric adaptation: back-projection, reprojection, patch errors, pseudo depth."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax import cameras
from frugal_jax.data import make_scene
from frugal_jax.losses import reprojection as rp

SIZE = 5


@pytest.fixture(scope="module")
def scene():
    return make_scene("object", width=48, height=48, views=6, test_views=1)


def _patch_pixels(scene, view, border=SIZE // 2):
    """(row, col) of pixels whose whole patch lies on the object and inside the image."""
    m = scene.depth[view] > 0
    ok = np.zeros_like(m)
    H, W = m.shape
    inner = np.ones((H - 2 * border, W - 2 * border), bool)
    for dr in range(-border, border + 1):
        for dc in range(-border, border + 1):
            inner &= m[border + dr:H - border + dr, border + dc:W - border + dc]
    ok[border:H - border, border:W - border] = inner
    return np.argwhere(ok)


def _patches(scene, view, rc):
    """Patch uv (P, S*S, 2), colours (P, S*S, 3) and per-pixel GT depth (P, S*S)."""
    off = np.asarray(rp.patch_offsets(SIZE)).astype(int)
    rows = rc[:, 0, None] + off[None, :, 1]
    cols = rc[:, 1, None] + off[None, :, 0]
    uv = np.stack([cols + 0.5, rows + 0.5], -1)
    return uv, scene.images[view][rows, cols], scene.depth[view][rows, cols]


def test_patch_offsets():
    off = np.asarray(rp.patch_offsets(5))
    assert off.shape == (25, 2)
    np.testing.assert_array_equal(off[12], [0, 0])
    np.testing.assert_array_equal(off[0], [-2, -2])
    np.testing.assert_array_equal(off[1], [-1, -2])  # u varies fastest
    assert len({tuple(o) for o in off}) == 25
    with pytest.raises(ValueError):
        rp.patch_offsets(4)


def test_reprojection_lands_on_gt_correspondence(scene):
    a, b = 0, int(rp.nearest_views(scene.c2w[scene.train_ids])[0])
    rc = np.argwhere(scene.depth[a] > 0)
    uv = np.stack([rc[:, 1] + 0.5, rc[:, 0] + 0.5], -1)
    t = scene.depth[a][rc[:, 0], rc[:, 1]].astype(np.float64)
    o, d = cameras.pixel_rays(scene.intrinsics[a], scene.c2w[a], uv)
    X = o + t[:, None] * d  # float64 oracle
    uv_gt, z_gt = cameras.project(X, scene.intrinsics[b], scene.c2w[b])
    pts = rp.backproject(jnp.asarray(uv, jnp.float32), jnp.asarray(t, jnp.float32),
                         jnp.asarray(scene.intrinsics[a], jnp.float32), jnp.asarray(scene.c2w[a], jnp.float32))
    np.testing.assert_allclose(np.asarray(pts), X, atol=2e-5)
    uv_b, z_b = rp.reproject(pts, jnp.asarray(scene.intrinsics[b], jnp.float32), jnp.asarray(scene.c2w[b], jnp.float32))
    assert np.max(np.abs(np.asarray(uv_b) - uv_gt)) < 1e-3
    np.testing.assert_allclose(np.asarray(z_b), z_gt, atol=1e-4)
    # the same point seen from its own view comes back to the pixel
    uv_a, _ = rp.reproject(pts, scene.intrinsics[a].astype(np.float32), scene.c2w[a].astype(np.float32))
    assert np.max(np.abs(np.asarray(uv_a) - uv)) < 1e-3


def _visible(scene, b, X, tol=0.03):
    """GT visibility of world points X (P, 3) in view b: in front, in the image, on the first surface."""
    uv, z = cameras.project(X, scene.intrinsics[b], scene.c2w[b])
    col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    inside = (z > 0) & (col >= 0) & (col < scene.width) & (row >= 0) & (row < scene.height)
    dist = np.linalg.norm(X - scene.c2w[b, :3, 3], axis=-1)
    db = scene.depth[b][np.clip(row, 0, scene.height - 1), np.clip(col, 0, scene.width - 1)]
    return inside & (np.abs(db - dist) < tol * dist)


def test_patch_error_small_with_gt_depth_large_with_wrong_depth(scene):
    a = 0
    b = int(rp.nearest_views(scene.c2w[scene.train_ids])[a])
    rc = _patch_pixels(scene, a)
    uv, rgb, dpix = _patches(scene, a, rc)
    # keep patches whose every pixel is seen in b (occlusion is not a depth error)
    o, d = cameras.pixel_rays(scene.intrinsics[a], scene.c2w[a], uv.reshape(-1, 2))
    X = o + dpix.reshape(-1, 1).astype(np.float64) * d
    vis = _visible(scene, b, X).reshape(len(rc), -1).all(1)
    assert vis.sum() >= 20
    uv, rgb, dpix = uv[vis], rgb[vis], dpix[vis]
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    args = (f32(scene.intrinsics[a]), f32(scene.c2w[a]), f32(scene.images[b]), f32(scene.intrinsics[b]), f32(scene.c2w[b]))
    err = lambda depth: np.asarray(rp.patch_reprojection_error(f32(rgb), f32(uv), f32(depth), args[0], args[1],
                                                               *args[2:]))
    e_pix = err(dpix)
    e_centre = err(dpix[:, SIZE * SIZE // 2])
    e_wrong = err(dpix[:, SIZE * SIZE // 2] * 1.3)
    # the checker / stripe textures alias at 48 px, so 5x5 patches are not exactly consistent
    # across views; the wrong depth is still several times worse
    assert e_pix.mean() < 0.2 and e_centre.mean() < 0.25
    assert e_wrong.mean() > 3 * e_pix.mean() and e_wrong.mean() > 2.5 * e_centre.mean()
    assert np.all((e_pix >= 0) & (e_pix <= 1))
    # single pixels (patch size 1, as for novel-view rays): small on the surface
    c = SIZE * SIZE // 2
    e1 = np.asarray(rp.patch_reprojection_error(f32(rgb[:, c:c + 1]), f32(uv[:, c:c + 1]), f32(dpix[:, c]), *args))
    assert np.median(e1) < 0.05


def test_patch_error_zero_on_lambertian_plane():
    """Exact Lambertian oracle: a smoothly textured plane z = 5 in front of camera a, rendered at
    pixel centres in both views; with the true depth the warped patches match up to bilinear error."""
    K, c2w_a, _ = _toy_cameras()
    c2w_b = cameras.look_at([0.7, 0.1, -4.2], [0.7, 0.0, 1.0], up=(0.0, -1.0, 0.0)).astype(np.float32)
    H = W = 16
    colour = lambda X: np.stack([0.5 + 0.4 * np.sin(1.8 * X[..., 0]) * np.cos(1.4 * X[..., 1]),
                                 0.5 + 0.3 * np.cos(0.5 * X[..., 0] + 0.3),
                                 0.4 + 0.3 * np.sin(0.6 * X[..., 1])], -1)
    plane_z = 1.0  # world z of the plane (camera a sits at z = -4: camera depth 5)

    def render(c2w):
        o, d = cameras.pixel_rays(K.astype(np.float64), c2w.astype(np.float64), cameras.pixel_centers(H, W))
        t = (plane_z - o[..., 2]) / d[..., 2]
        return colour(o + t[..., None] * d), t

    img_a, t_a = render(c2w_a)
    img_b, _ = render(c2w_b)
    rc = np.argwhere(np.ones((H, W), bool))
    rc = rc[(rc[:, 0] >= 2) & (rc[:, 0] < H - 2) & (rc[:, 1] >= 2) & (rc[:, 1] < W - 2)]
    off = np.asarray(rp.patch_offsets(SIZE)).astype(int)
    rows, cols = rc[:, 0, None] + off[None, :, 1], rc[:, 1, None] + off[None, :, 0]
    uv = np.stack([cols + 0.5, rows + 0.5], -1).astype(np.float32)
    rgb = img_a[rows, cols].astype(np.float32)
    f = lambda depth: np.asarray(rp.patch_reprojection_error(rgb, uv, depth.astype(np.float32), K, c2w_a,
                                                             img_b.astype(np.float32), K, c2w_b))
    e_pix, e_centre = f(t_a[rows, cols]), f(t_a[rc[:, 0], rc[:, 1]])
    X = rp.backproject(uv.reshape(-1, 2), t_a[rows, cols].reshape(-1).astype(np.float32), K, c2w_a)
    uv_b, _ = cameras.project(np.asarray(X, np.float64), K.astype(np.float64), c2w_b.astype(np.float64))
    seen = np.all((uv_b >= 0.5) & (uv_b <= W - 0.5), -1).reshape(len(rc), -1).all(1)  # patches inside view b
    assert seen.sum() > 20
    assert e_pix[seen].max() < 0.02 and e_centre[seen].max() < 0.02
    assert f(t_a[rc[:, 0], rc[:, 1]] * 1.3)[seen].mean() > 5 * e_centre[seen].mean()


def _toy_cameras():
    K = cameras.intrinsics(20.0, 20.0, 8.0, 8.0).astype(np.float32)
    c2w_a = cameras.look_at([0.0, 0.0, -4.0], [0.0, 0.0, 0.0], up=(0.0, -1.0, 0.0)).astype(np.float32)
    c2w_b = cameras.look_at([1.0, 0.0, -4.0], [1.0, 0.0, 0.0], up=(0.0, -1.0, 0.0)).astype(np.float32)
    return K, c2w_a, c2w_b


def test_behind_camera_and_out_of_view_are_maximal_with_finite_gradients():
    K, c2w_a, c2w_b = _toy_cameras()
    image = np.random.default_rng(0).uniform(size=(16, 16, 3)).astype(np.float32)
    off = np.asarray(rp.patch_offsets(SIZE))
    uv = (np.array([[8.0, 8.0]]) + off)[None].astype(np.float32)  # (1, 25, 2)
    rgb = np.random.default_rng(1).uniform(size=(1, 25, 3)).astype(np.float32)
    # b looks the other way: every point in front of a is behind b
    c2w_back = cameras.look_at([0.0, 0.0, 10.0], [0.0, 0.0, 20.0], up=(0.0, -1.0, 0.0)).astype(np.float32)
    # b far to the side: points land out of its image
    c2w_side = cameras.look_at([50.0, 0.0, -4.0], [50.0, 0.0, 0.0], up=(0.0, -1.0, 0.0)).astype(np.float32)

    vg = jax.jit(jax.value_and_grad(lambda depth, c2w_dst: rp.patch_reprojection_error(
        rgb, uv, depth, K, c2w_a, image, K, c2w_dst)[0]))

    for c2w_dst in (c2w_back, c2w_side):
        for depth in (jnp.array([4.0]), jnp.full((1, 25), 4.0)):
            val, g = vg(depth, c2w_dst)
            assert float(val) == 1.0
            assert np.all(np.isfinite(np.asarray(g)))
    # exactly on the camera plane of b (z = 0) and a point at a's centre (depth 0)
    c2w_plane = cameras.look_at([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], up=(0.0, -1.0, 0.0)).astype(np.float32)
    val, g = vg(jnp.array([4.0]), c2w_plane)
    assert np.isfinite(float(val)) and np.all(np.isfinite(np.asarray(g)))
    val, g = vg(jnp.array([0.0]), c2w_b)
    assert np.isfinite(float(val)) and np.all(np.isfinite(np.asarray(g)))
    # in view: a valid error below 1 with a finite, non-zero gradient
    val, g = vg(jnp.array([4.0]), c2w_b)
    assert float(val) < 1.0 and np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g).sum()) > 0


def test_sample_image_bilinear_and_bounds():
    rng = np.random.default_rng(2)
    img = rng.uniform(size=(5, 7, 3)).astype(np.float32)
    # pixel centres read the pixels exactly
    rc = np.array([[0, 0], [4, 6], [2, 3]])
    c, ok = rp.sample_image(img, np.stack([rc[:, 1] + 0.5, rc[:, 0] + 0.5], -1).astype(np.float32))
    np.testing.assert_allclose(np.asarray(c), img[rc[:, 0], rc[:, 1]], atol=1e-6)
    assert np.all(np.asarray(ok))
    # a general point: NumPy bilinear oracle
    u, v = 3.2, 2.9
    x, y = u - 0.5, v - 0.5
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0
    want = ((1 - fy) * ((1 - fx) * img[y0, x0] + fx * img[y0, x0 + 1])
            + fy * ((1 - fx) * img[y0 + 1, x0] + fx * img[y0 + 1, x0 + 1]))
    c, ok = rp.sample_image(img, np.array([[u, v]], np.float32))
    np.testing.assert_allclose(np.asarray(c)[0], want, atol=1e-6)
    _, ok = rp.sample_image(img, np.array([[0.49, 2.0], [6.51, 2.0], [3.0, 0.49], [3.0, 4.51], [0.5, 4.5], [6.5, 0.5]],
                                          np.float32))
    np.testing.assert_array_equal(np.asarray(ok), [False, False, False, False, True, True])


def test_backproject_ndc_inverts_ndc_rays():
    rng = np.random.default_rng(3)
    W, H, f, near = 40, 30, 35.0, 1.0
    K = cameras.intrinsics(f, f, W / 2, H / 2)
    c2w = np.eye(4)
    c2w[:3, 3] = [0.1, -0.05, 0.02]
    uv = rng.uniform([0, 0], [W, H], size=(64, 2))
    z = rng.uniform(1.2, 30.0, size=64)
    o, d = cameras.pixel_rays(K, c2w, uv)
    X = o + ((z - o[:, 2]) / d[:, 2])[:, None] * d  # world point at metric z
    o_ndc, d_ndc = cameras.ndc_rays(o, d, f, f, W, H, near)
    ax, ay = 2 * f / W, 2 * f / H
    X_ndc = np.stack([ax * X[:, 0] / X[:, 2], ay * X[:, 1] / X[:, 2], 1 - 2 * near / X[:, 2]], -1)
    t = (X_ndc[:, 2] - o_ndc[:, 2]) / d_ndc[:, 2]
    np.testing.assert_allclose(o_ndc + t[:, None] * d_ndc, X_ndc, atol=1e-9)  # the point is on the NDC ray
    np.testing.assert_allclose(np.asarray(rp.z_to_ndc_t(z, near)), t, atol=1e-6)
    np.testing.assert_allclose(np.asarray(rp.ndc_t_to_z(jnp.asarray(t), near)), z, rtol=1e-5)
    back = rp.backproject_ndc(jnp.asarray(uv, jnp.float32), jnp.asarray(t, jnp.float32),
                              jnp.asarray(K, jnp.float32), jnp.asarray(c2w, jnp.float32), near)
    np.testing.assert_allclose(np.asarray(back), X, rtol=1e-5, atol=1e-5)
    # t' = 1 (infinity) stays finite, with a finite gradient
    g = jax.grad(lambda tt: rp.backproject_ndc(jnp.asarray(uv[:1], jnp.float32), tt, K.astype(np.float32),
                                               c2w.astype(np.float32), near).sum())(jnp.ones(1))
    assert np.all(np.isfinite(np.asarray(g)))


def test_patch_error_ndc_matches_pinhole():
    K, c2w_a, c2w_b = _toy_cameras()  # cameras look along +z (world = NDC frame after moving them)
    c2w_a = np.eye(4, dtype=np.float32)
    c2w_b = np.eye(4, dtype=np.float32)
    c2w_b[0, 3] = 0.3
    image = np.random.default_rng(4).uniform(size=(16, 16, 3)).astype(np.float32)
    off = np.asarray(rp.patch_offsets(3))
    uv = (np.array([[[8.0, 8.0]], [[6.5, 9.5]]]) + off[None]).astype(np.float32)
    rgb = np.random.default_rng(5).uniform(size=(2, 9, 3)).astype(np.float32)
    z = np.array([3.0, 5.0])
    centre = uv[:, 4]
    n = np.linalg.norm(np.stack([(centre[:, 0] - 8) / 20, (centre[:, 1] - 8) / 20, np.ones(2)], -1), axis=-1)
    e_pin = rp.patch_reprojection_error(rgb, uv, (z * n).astype(np.float32), K, c2w_a, image, K, c2w_b)
    e_ndc = rp.patch_reprojection_error(rgb, uv, rp.z_to_ndc_t(z.astype(np.float32)), K, c2w_a, image, K, c2w_b,
                                        ndc=True)
    np.testing.assert_allclose(np.asarray(e_ndc), np.asarray(e_pin), atol=1e-5)


def test_nearest_views_brute_force(scene):
    rng = np.random.default_rng(6)
    for c2w in (scene.c2w, np.tile(np.eye(4), (5, 1, 1)) + 0.0):
        c2w = c2w.copy()
        if c2w.shape[0] == 5:  # ties: centres on a line at equal spacing
            c2w[:, 0, 3] = [0.0, 1.0, 2.0, 3.0, 4.0]
        got = np.asarray(rp.nearest_views(c2w))
        c = c2w[:, :3, 3]
        for i in range(len(c)):
            best, bd = -1, np.inf
            for j in range(len(c)):
                dd = np.sum((c[i] - c[j]) ** 2)
                if j != i and dd < bd:  # strict: the first of equals wins
                    best, bd = j, dd
            assert got[i] == best
    c2w = np.tile(np.eye(4), (7, 1, 1))
    c2w[:, :3, 3] = rng.normal(size=(7, 3))
    assert np.all(np.asarray(rp.nearest_views(c2w)) != np.arange(7))
    with pytest.raises(ValueError):
        rp.nearest_views(np.eye(4)[None])


def test_select_pseudo_depth_against_numpy():
    rng = np.random.default_rng(7)
    errors = rng.uniform(0, 1.2, size=(3, 50)).astype(np.float32)
    errors[:, 0] = 0.5  # a tie: the lowest scale wins
    depths = rng.uniform(1, 5, size=(3, 50)).astype(np.float32)
    out = rp.select_pseudo_depth(jnp.asarray(errors), jnp.asarray(depths), threshold=0.9)
    s = np.argmin(errors, axis=0)
    e = errors[s, np.arange(50)]
    np.testing.assert_array_equal(np.asarray(out.scale), s)
    assert int(out.scale[0]) == 0
    np.testing.assert_allclose(np.asarray(out.depth), depths[s, np.arange(50)])
    np.testing.assert_array_equal(np.asarray(out.accepted), e < 0.9)
    np.testing.assert_allclose(np.asarray(out.weight), np.exp(-e), rtol=1e-6)
    # pseudo depth and weight are detached
    g = jax.grad(lambda dd: rp.select_pseudo_depth(jnp.asarray(errors), dd).depth.sum())(jnp.asarray(depths))
    assert float(jnp.abs(g).sum()) == 0.0


def test_geometric_adaptation_loss_formula():
    rng = np.random.default_rng(8)
    depths = rng.uniform(1, 5, size=(3, 20))
    pseudo = rng.uniform(1, 5, size=20)
    acc = rng.uniform(size=20) < 0.6
    w = rng.uniform(0.4, 1.0, size=20)
    for norm, rho in (("l2", np.square), ("l1", np.abs)):
        want = (w[acc] * rho(depths[:, acc] - pseudo[acc])).sum() / (3 * acc.sum())
        got = rp.geometric_adaptation_loss(jnp.asarray(depths), jnp.asarray(pseudo), jnp.asarray(acc),
                                           jnp.asarray(w), norm=norm)
        np.testing.assert_allclose(float(got), want, rtol=1e-5)
    none = jnp.zeros(20, bool)
    val, g = jax.value_and_grad(rp.geometric_adaptation_loss)(jnp.asarray(depths), jnp.asarray(pseudo), none,
                                                              jnp.asarray(w))
    assert float(val) == 0.0 and np.all(np.isfinite(np.asarray(g)))
    # the gradient reaches every scale's depth but not the pseudo depth
    gd, gp = jax.grad(rp.geometric_adaptation_loss, argnums=(0, 1))(jnp.asarray(depths), jnp.asarray(pseudo),
                                                                     jnp.asarray(acc), jnp.asarray(w))
    assert np.all(np.asarray(gd)[:, acc] != 0) and float(jnp.abs(gp).sum()) == 0.0
