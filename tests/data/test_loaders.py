"""Format loaders against fixture scenes written here, per the published formats.

The tiny writers below follow the formats' own documentation (NeRF's Blender
jsons, LLFF's poses_bounds.npy, IDR's cameras.npz), not frugal_jax's writers, and
the ray oracles are the formats' own formulas, so a convention slip in a loader
shows up as a ray mismatch.
"""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from frugal_jax import cameras
from frugal_jax.data import dtu as dtu_mod
from frugal_jax.data import synthetic
from frugal_jax.data._checks import uniform_view_indices
from frugal_jax.data.errors import SceneFormatError
from frugal_jax.data.load import detect_format, load_scene

GL = np.diag([1.0, -1.0, -1.0, 1.0])  # written out here so the tests do not trust opengl_to_opencv


# ----------------------------------------------------------------------------- tiny writers


def _png(path: Path, pixels: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, pixels)


def _exr(path: Path, depth: np.ndarray) -> None:
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"Z": depth.astype(np.float32)}).write(str(path))


def _rand_u8(rng, shape):
    return rng.integers(0, 256, size=shape, dtype=np.uint8)


def write_blender(root: Path, c2w_cv: np.ndarray, splits: dict, width: int, height: int, angle_x: float,
                  rng, alpha: bool = True, depth: bool = False) -> dict:
    """Write a Blender scene; returns {view index: (rgba uint8, depth or None)} in train/val/test order."""
    pixels, i = {}, 0
    for split, ids in splits.items():
        frames = []
        for j, v in enumerate(ids):
            rel = f"./{split}/r_{j}"
            img = _rand_u8(rng, (height, width, 4 if alpha else 3))
            _png(root / f"{split}/r_{j}.png", img)
            d = None
            if depth:
                d = rng.uniform(2.0, 6.0, (height, width)).astype(np.float32)
                d[0, 0] = np.inf  # background: no hit
                _exr(root / f"{split}/r_{j}_depth.exr", d)
            frames.append({"file_path": rel, "rotation": 0.0, "transform_matrix": (c2w_cv[v] @ GL).tolist()})
            pixels[i] = (img, d)
            i += 1
        (root / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": angle_x, "frames": frames}))
    return pixels


def write_llff(root: Path, c2w_cv: np.ndarray, bounds: np.ndarray, hwf: tuple, images: np.ndarray,
               folder: str = "images") -> None:
    """Write poses_bounds.npy (columns [down, right, back, t, hwf]) and the images."""
    down, right, back = c2w_cv[:, :3, 1], c2w_cv[:, :3, 0], -c2w_cv[:, :3, 2]
    mats = np.stack([down, right, back, c2w_cv[:, :3, 3], np.broadcast_to(hwf, down.shape)], axis=-1)
    root.mkdir(parents=True, exist_ok=True)
    np.save(root / "poses_bounds.npy", np.concatenate([mats.reshape(-1, 15), bounds], axis=1))
    for i, img in enumerate(images):
        _png(root / folder / f"IMG_{i:04d}.png", img)


def write_dtu(root: Path, K: np.ndarray, c2w_cv: np.ndarray, S: np.ndarray, images: np.ndarray, masks,
              rng) -> None:
    """Write cameras.npz (world_mat_i = lambda [K [R|t] S^-1; 0 0 0 1], scale_mat_i = S) and image/, mask/."""
    cams = {}
    for i, c2w in enumerate(c2w_cv):
        w2c = np.linalg.inv(c2w)
        world = np.eye(4)
        world[:3, :4] = rng.uniform(0.5, 3.0) * (K[i] @ w2c[:3, :4] @ np.linalg.inv(S))
        cams[f"world_mat_{i}"], cams[f"scale_mat_{i}"] = world, S
    root.mkdir(parents=True, exist_ok=True)
    np.savez(root / "cameras.npz", **cams)
    for i, img in enumerate(images):
        _png(root / "image" / f"{i:06d}.png", img)
        if masks is not None:
            _png(root / "mask" / f"{i:03d}.png", masks[i])


# ----------------------------------------------------------------------------- generating cameras


def forward_cameras(n: int, rng) -> np.ndarray:
    """(n, 4, 4) forward-facing OpenCV cameras in an arbitrary rigid frame."""
    eyes = np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.1, 0.1, n)], -1)
    local = np.stack([cameras.look_at(e, np.array([0.0, 0.0, 4.0]) + rng.normal(0, 0.1, 3), up=(0, -1, 0))
                      for e in eyes])
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = q * np.sign(np.linalg.det(q)), rng.normal(0, 2, 3)
    return T @ local


def gl_rays(c2w_gl: np.ndarray, focal: float, width: int, height: int):
    """NeRF's ray formula (OpenGL camera, looking down -z) at pixel centres (col + 0.5, row + 0.5)."""
    v, u = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    d = np.stack([(u - 0.5 * width) / focal, -(v - 0.5 * height) / focal, -np.ones_like(u)], -1)
    d = d @ c2w_gl[:3, :3].T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return np.broadcast_to(c2w_gl[:3, 3], d.shape), d


def assert_rays_close(a, b, tol=1e-5):
    np.testing.assert_allclose(a[0], b[0], atol=tol, rtol=0)
    np.testing.assert_allclose(a[1], b[1], atol=tol, rtol=0)


# ----------------------------------------------------------------------------- Blender


@pytest.fixture
def blender_scene(tmp_path):
    rng = np.random.default_rng(0)
    c2w = cameras.sphere_poses(6, 4.0)
    splits = {"train": [0, 1, 2], "val": [3], "test": [4, 5]}
    pixels = write_blender(tmp_path, c2w, splits, width=8, height=6, angle_x=0.69, rng=rng, depth=True)
    return tmp_path, c2w, pixels


def test_blender_rays_match_nerf_formula(blender_scene):
    root, c2w, _ = blender_scene
    scene = load_scene(root)
    assert detect_format(root) == "blender" and scene.fmt == "blender"
    focal = 0.5 * 8 / np.tan(0.5 * 0.69)
    np.testing.assert_allclose(scene.intrinsics[0], [[focal, 0, 4], [0, focal, 3], [0, 0, 1]], atol=1e-12)
    for i in range(6):
        assert_rays_close(scene.rays(i), gl_rays(c2w[i] @ GL, focal, 8, 6))
        np.testing.assert_allclose(scene.c2w[i], c2w[i], atol=1e-12)  # OpenCV in, OpenCV out
    assert scene.train_ids.tolist() == [0, 1, 2] and scene.val_ids.tolist() == [3]
    assert scene.test_ids.tolist() == [4, 5]
    assert (scene.near, scene.far) == (2.0, 6.0)
    np.testing.assert_array_equal(scene.bbox, [[-1.5] * 3, [1.5] * 3])


@pytest.mark.parametrize("white", [True, False])
def test_blender_images_masks_depth_round_trip(blender_scene, white):
    root, _, pixels = blender_scene
    scene = load_scene(root, white_background=white)
    bg = 1.0 if white else 0.0
    for i, (img, depth) in pixels.items():
        rgb, a = img[..., :3] / 255.0, img[..., 3:] / 255.0
        np.testing.assert_allclose(scene.images[i], rgb * a + bg * (1 - a), atol=1e-6)
        np.testing.assert_allclose(scene.masks[i], a[..., 0], atol=1e-6)
        np.testing.assert_allclose(scene.depth[i], np.where(np.isfinite(depth), depth, 0.0), atol=1e-6)
    assert scene.images.dtype == np.float32 and scene.images.shape == (6, 6, 8, 3)
    assert np.isfinite(scene.depth).all()
    np.testing.assert_array_equal(scene.background, [bg] * 3)


def test_blender_downsample_area_averages_and_scales_k(tmp_path):
    rng = np.random.default_rng(1)
    c2w = cameras.sphere_poses(3, 4.0)
    pixels = write_blender(tmp_path, c2w, {"train": [0, 1], "test": [2]}, 8, 8, 0.8, rng, alpha=False)
    full, half = load_scene(tmp_path), load_scene(tmp_path, downsample=2)
    assert half.images.shape == (3, 4, 4, 3) and half.masks is None and half.background is None
    blocks = (pixels[0][0] / 255.0).reshape(4, 2, 4, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(half.images[0], blocks, atol=1e-6)
    np.testing.assert_allclose(half.intrinsics[:, :2], full.intrinsics[:, :2] / 2, atol=1e-12)
    # a downsampled pixel centre sees the point between its four parents' centres
    o, d = half.rays(1, np.array([1.5, 2.5]))
    o2, d2 = full.rays(1, np.array([3.0, 5.0]))
    np.testing.assert_allclose(d, d2, atol=1e-12)


def test_blender_views_sample_uniformly(tmp_path):
    rng = np.random.default_rng(2)
    c2w = cameras.sphere_poses(12, 4.0)
    write_blender(tmp_path, c2w, {"train": list(range(10)), "test": [10, 11]}, 4, 4, 0.8, rng, alpha=False)
    assert load_scene(tmp_path, views=3).train_ids.tolist() == [0, 4, 9]  # round(4.5) = 4 (half to even)
    assert load_scene(tmp_path, views=10).train_ids.tolist() == list(range(10))


# ----------------------------------------------------------------------------- view sampling


def test_uniform_view_indices_follow_frugalnerf_protocol():
    # Python's round of linspace(0, M - 1, n), as in FrugalNeRF / RegNeRF
    for m, n in [(17, 2), (17, 3), (17, 4), (6, 3), (4, 3), (10, 1), (5, 5)]:
        want = sorted({round(x) for x in np.linspace(0, m - 1, n)})
        assert uniform_view_indices(m, n).tolist() == want
    assert uniform_view_indices(17, 4).tolist() == [0, 5, 11, 16]
    assert uniform_view_indices(6, 3).tolist() == [0, 2, 5]  # 2.5 rounds to 2


# ----------------------------------------------------------------------------- LLFF


def _llff_fixture(root, rng, n=10, size=(6, 8), folder="images", pose_factor=1):
    c2w = forward_cameras(n, rng)
    h, w = size
    focal = 7.0
    bounds = np.stack([rng.uniform(2.0, 2.5, n), rng.uniform(6.0, 8.0, n)], -1)
    images = _rand_u8(rng, (n, h, w, 3))
    hwf = (h * pose_factor, w * pose_factor, focal * pose_factor)
    write_llff(root, c2w, bounds, hwf, images, folder)
    return c2w, bounds, focal, images


def _undo_llff(scene, i, uv=None):
    """Rays of view i mapped back to the file's world frame via meta['recenter'] and meta['scale']."""
    o, d = scene.rays(i, uv)
    inv = np.linalg.inv(scene.meta["recenter"])
    return (o @ inv[:3, :3].T + inv[:3, 3]) / scene.meta["scale"], d @ inv[:3, :3].T


def test_llff_rays_after_undoing_recenter_and_scale(tmp_path):
    rng = np.random.default_rng(3)
    c2w, bounds, focal, images = _llff_fixture(tmp_path, rng)
    scene = load_scene(tmp_path)
    assert scene.fmt == "llff" and scene.ndc
    K = cameras.intrinsics(focal, focal, 4.0, 3.0)
    for i in range(10):
        want = cameras.pixel_rays(K, c2w[i], cameras.pixel_centers(6, 8))
        assert_rays_close(_undo_llff(scene, i), want)
        np.testing.assert_allclose(scene.images[i], images[i] / 255.0, atol=1e-6)
    scale = 1.0 / (bounds.min() * 0.75)
    assert scene.meta["scale"] == pytest.approx(scale, rel=1e-12)
    assert scene.near == pytest.approx(0.9 * bounds.min() * scale) and scene.near == pytest.approx(1.2)
    assert scene.far == pytest.approx(bounds.max() * scale)
    np.testing.assert_allclose(cameras.average_pose(scene.c2w), np.eye(4), atol=1e-9)  # recentred
    np.testing.assert_array_equal(scene.bbox, [[-1.5, -1.67, -1.0], [1.5, 1.67, 1.0]])
    assert scene.test_ids.tolist() == [0, 8]
    assert scene.train_ids.tolist() == [1, 2, 3, 4, 5, 6, 7, 9]


def test_llff_images_k_folder_scales_focal(tmp_path):
    rng = np.random.default_rng(4)
    # poses record the full resolution (4x); images_4/ holds the 6x8 images
    c2w, _, focal, images = _llff_fixture(tmp_path, rng, folder="images_4", pose_factor=4)
    scene = load_scene(tmp_path, downsample=4, views=3)
    assert scene.meta["image_folder"] == "images_4" and scene.images.shape == (10, 6, 8, 3)
    K = cameras.intrinsics(focal, focal, 4.0, 3.0)
    for i in (0, 5):
        assert_rays_close(_undo_llff(scene, i), cameras.pixel_rays(K, c2w[i], cameras.pixel_centers(6, 8)))
    # candidates [1..7, 9]: round(linspace(0, 7, 3)) = [0, 4, 7] (3.5 -> 4)
    assert scene.train_ids.tolist() == [1, 5, 9]


def test_llff_area_downsample_without_images_k(tmp_path):
    rng = np.random.default_rng(5)
    c2w, _, focal, images = _llff_fixture(tmp_path, rng, size=(8, 12))
    scene = load_scene(tmp_path, downsample=2, ndc=False)
    assert scene.images.shape == (10, 4, 6, 3) and not scene.ndc
    K = cameras.intrinsics(focal / 2, focal / 2, 3.0, 2.0)
    assert_rays_close(_undo_llff(scene, 3), cameras.pixel_rays(K, c2w[3], cameras.pixel_centers(4, 6)))
    np.testing.assert_allclose(scene.images[3], (images[3] / 255.0).reshape(4, 2, 6, 2, 3).mean((1, 3)),
                               atol=1e-6)
    # without NDC the box holds every camera's frustum between near and far
    for i in range(10):
        o, d = scene.rays(i)
        for t in (scene.near, scene.far):
            p = (o + t * d).reshape(-1, 3)
            assert (p >= scene.bbox[0] - 1e-9).all() and (p <= scene.bbox[1] + 1e-9).all()


# ----------------------------------------------------------------------------- DTU


def _random_rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.mark.parametrize("seed", range(5))
def test_dtu_decomposition_recovers_k_r_t(seed):
    rng = np.random.default_rng(seed)
    K = np.array([[rng.uniform(300, 3000), rng.uniform(-5, 5), rng.uniform(100, 800)],
                  [0.0, rng.uniform(300, 3000), rng.uniform(100, 600)], [0.0, 0.0, 1.0]])
    R, t = _random_rotation(rng), rng.normal(0, 3, 3)
    lam = rng.uniform(0.1, 10) * rng.choice([-1.0, 1.0])
    P = lam * K @ np.concatenate([R, t[:, None]], 1)
    K2, R2, t2 = dtu_mod.decompose_projection(P)
    np.testing.assert_allclose(K2, K, atol=1e-6 * np.abs(K).max(), rtol=0)
    np.testing.assert_allclose(R2, R, atol=1e-6)
    np.testing.assert_allclose(t2, t, atol=1e-6)
    assert np.linalg.det(R2) == pytest.approx(1.0) and (np.diag(K2) > 0).all()


def _undo_dtu(scene, i, uv=None):
    """Rays of view i mapped from the normalised frame to the world frame by scale_mat_i."""
    o, d = scene.rays(i, uv)
    S = scene.meta["scale_mat"][i]
    d = d @ S[:3, :3].T
    return o @ S[:3, :3].T + S[:3, 3], d / np.linalg.norm(d, axis=-1, keepdims=True)


@pytest.fixture
def dtu_scene(tmp_path):
    rng = np.random.default_rng(6)
    n, h, w = 9, 6, 8
    c2w = cameras.sphere_poses(n, 3.0)
    K = np.stack([cameras.intrinsics(rng.uniform(6, 9), rng.uniform(6, 9), 4 + rng.normal(0, 0.2),
                                     3 + rng.normal(0, 0.2)) for _ in range(n)])
    S = np.diag([2.5, 2.5, 2.5, 1.0])
    S[:3, 3] = rng.normal(0, 1, 3)
    images = _rand_u8(rng, (n, h, w, 3))
    masks = (rng.uniform(size=(n, h, w, 3)) > 0.5).astype(np.uint8) * rng.integers(1, 256, size=(n, h, w, 3),
                                                                                        dtype=np.uint8)
    write_dtu(tmp_path, K, c2w, S, images, masks, rng)
    return tmp_path, K, c2w, S, images, masks


def test_dtu_rays_images_masks(dtu_scene):
    root, K, c2w, S, images, masks = dtu_scene
    scene = load_scene(root)
    assert scene.fmt == "dtu" and not scene.ndc
    for i in range(9):
        np.testing.assert_allclose(scene.intrinsics[i], K[i], atol=1e-9)
        assert_rays_close(scene.rays(i), cameras.pixel_rays(K[i], c2w[i], cameras.pixel_centers(6, 8)))
        o, d = _undo_dtu(scene, i)  # the world frame: the normalised one mapped by scale_mat
        np.testing.assert_allclose(o[0, 0], c2w[i, :3, 3] @ S[:3, :3].T + S[:3, 3], atol=1e-9)
        np.testing.assert_allclose(scene.images[i], images[i] / 255.0, atol=1e-6)
        np.testing.assert_array_equal(scene.masks[i], masks[i].max(-1) > 0)
    np.testing.assert_allclose(scene.meta["scale_mat"][0], S)
    assert scene.near == pytest.approx(2.0) and scene.far == pytest.approx(4.0)
    assert scene.test_ids.tolist() == [0, 8] and scene.train_ids.tolist() == list(range(1, 8))
    np.testing.assert_array_equal(scene.bbox, [[-1.0] * 3, [1.0] * 3])


def test_dtu_explicit_ids_keep_given_order(dtu_scene):
    root = dtu_scene[0]
    scene = load_scene(root, train_ids=[5, 2, 7, 0], test_ids=[1, 3], views=3)
    assert scene.train_ids.tolist() == [5, 2, 7] and scene.test_ids.tolist() == [1, 3]
    assert load_scene(root, train_ids=[5, 2, 7, 0]).test_ids.tolist() == [1, 3, 4, 6, 8]


# ----------------------------------------------------------------------------- frugal_jax's own writer


@pytest.mark.parametrize("fmt,name", [("blender", "object"), ("llff", "forward"), ("dtu", "object")])
def test_synthetic_writer_round_trip(tmp_path, fmt, name):
    src = synthetic.make_scene(name, width=16, height=12, views=9, seed=0, test_views=2)
    synthetic.write_scene(src, fmt, tmp_path)
    scene = load_scene(tmp_path, fmt=fmt)
    # Blender files list train, val, test (val may repeat test views); the other formats keep the order
    order = np.concatenate([src.train_ids, src.val_ids, src.test_ids]) if fmt == "blender" else np.arange(src.n_views)
    assert scene.n_views == len(order) and (scene.height, scene.width) == (src.height, src.width)
    want_images = np.asarray(src.images, np.float64)
    if fmt == "dtu" and src.background is not None:  # DTU images are opaque: written on black
        want_images = want_images - (1.0 - src.masks[..., None]) * src.background
    undo = {"llff": _undo_llff, "dtu": _undo_dtu}.get(fmt, lambda sc, j: sc.rays(j))
    for i, j in enumerate(order):
        assert_rays_close(undo(scene, i), src.rays(j))
        # 8-bit files: RGB and alpha each rounded, so a composited pixel is within ~1/255
        np.testing.assert_allclose(scene.images[i], want_images[j], atol=1.5 / 255)
        if fmt == "blender" and src.depth is not None:
            np.testing.assert_allclose(scene.depth[i], np.nan_to_num(src.depth[j], posinf=0.0), atol=1e-6)
        if fmt != "llff" and src.masks is not None:
            tol = 0.5 / 255 if fmt == "blender" else 0.0  # alpha in 8 bits; DTU masks are alpha >= 0.5
            want = src.masks[j] if fmt == "blender" else src.masks[j] >= 0.5
            np.testing.assert_allclose(scene.masks[i], want, atol=tol + 1e-6)
    if fmt == "llff":  # the writer's images_4/ is read for downsample=4: its pixel centres are 4x apart
        small = load_scene(tmp_path, downsample=4)
        assert small.meta["image_folder"] == "images_4" and small.width == src.width // 4
        uv = cameras.pixel_centers(small.height, small.width)
        assert_rays_close(_undo_llff(small, 1, uv), src.rays(1, 4 * uv))


# ----------------------------------------------------------------------------- errors that are not file faults


def test_missing_path_and_unknown_folder(tmp_path):
    with pytest.raises(SceneFormatError, match="does not exist"):
        load_scene(tmp_path / "nope")
    with pytest.raises(SceneFormatError, match="transforms_train.json.*poses_bounds.npy.*cameras.npz"):
        load_scene(tmp_path)


def test_bad_arguments_are_value_errors(blender_scene):
    root = blender_scene[0]
    with pytest.raises(ValueError, match="unknown scene format"):
        load_scene(root, fmt="colmap")
    with pytest.raises(ValueError, match="ndc"):
        load_scene(root, ndc=True)
    with pytest.raises(ValueError, match="downsample"):
        load_scene(root, downsample=1.5)
