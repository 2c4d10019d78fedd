"""RealEstate-10K loader: published camera-file format, 0/10/20/30 protocol, bad input, synthetic round trip.

The tiny writer below follows the published format (URL line, then
``timestamp fx fy cx cy 0 0`` and a row-major 3x4 world-to-camera matrix,
intrinsics normalised by the image size), and the ray oracle is the format's
own formula (origin -R^T t, direction R^T K^-1 [u, v, 1]), so it does not
trust the loader's or the synthetic writer's conventions.
"""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from frugal_jax.data import make_scene, write_scene
from frugal_jax.data.errors import SceneFormatError
from frugal_jax.data.load import detect_format, load_scene
from frugal_jax.data.re10k import DEFAULT_FAR, DEFAULT_NEAR, load_re10k, looks_like_re10k

W, H = 8, 6
STEP = 33366


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _fixture(root: Path, n: int = 12, seed: int = 0, name: str = "0a1b2c3d4e5f6789") -> dict:
    """Write an RE10K sequence of n random frames; returns its cameras and pixels."""
    rng = np.random.default_rng(seed)
    intr = np.stack([rng.uniform(0.8, 1.2, n), rng.uniform(0.9, 1.5, n),
                     rng.uniform(0.4, 0.6, n), rng.uniform(0.4, 0.6, n)], -1)
    R = np.stack([_rotation(rng) for _ in range(n)])
    t = rng.normal(size=(n, 3))
    images = rng.integers(0, 256, size=(n, H, W, 3), dtype=np.uint8)
    lines = ["https://www.youtube.com/watch?v=abcdefghijk"]
    (root / "frames").mkdir(parents=True, exist_ok=True)
    for i in range(n):
        ts = 1000000 + STEP * i
        pose = np.concatenate([R[i], t[i][:, None]], axis=1).reshape(-1)
        lines.append(" ".join([str(ts)] + [repr(float(x)) for x in intr[i]] + ["0", "0"]
                              + [repr(float(x)) for x in pose]))
        iio.imwrite(root / "frames" / f"{ts}.png", images[i])
    (root / f"{name}.txt").write_text("\n".join(lines) + "\n")
    return {"intr": intr, "R": R, "t": t, "images": images, "lines": lines, "camera": root / f"{name}.txt"}


def _oracle_rays(cam: dict, i: int, uv: np.ndarray, k: int = 1):
    fx, fy, cx, cy = cam["intr"][i] * np.array([W, H, W, H]) / k
    d_cam = np.stack([(uv[..., 0] - cx) / fx, (uv[..., 1] - cy) / fy, np.ones(uv.shape[:-1])], -1)
    d = d_cam @ cam["R"][i]  # R^T d_cam, row-vector form
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return np.broadcast_to(-cam["R"][i].T @ cam["t"][i], d.shape), d


# ----------------------------------------------------------------------------- the published format


def test_loads_published_format(tmp_path):
    cam = _fixture(tmp_path)
    assert detect_format(tmp_path) == "re10k"
    scene = load_scene(tmp_path)
    assert scene.fmt == "re10k" and not scene.ndc and scene.n_views == 12 and (scene.height, scene.width) == (H, W)
    np.testing.assert_allclose(scene.images, cam["images"] / 255.0, atol=1e-7)
    uv = np.array([[0.5, 0.5], [W - 0.5, 0.5], [3.25, 4.75], [W - 0.5, H - 0.5]])
    for i in range(scene.n_views):
        o, d = scene.rays(i, uv)
        o_ref, d_ref = _oracle_rays(cam, i, uv)
        np.testing.assert_allclose(o, o_ref, atol=1e-9)
        np.testing.assert_allclose(d, d_ref, atol=1e-9)
    K0 = scene.intrinsics[0]
    np.testing.assert_allclose([K0[0, 0], K0[1, 1], K0[0, 2], K0[1, 2]], cam["intr"][0] * [W, H, W, H])
    assert scene.meta["sequence"] == "0a1b2c3d4e5f6789"
    assert scene.meta["url"] == cam["lines"][0]
    np.testing.assert_array_equal(scene.meta["timestamps"], 1000000 + STEP * np.arange(12))
    assert scene.meta["files"][3] == f"frames/{1000000 + 3 * STEP}.png"
    assert (scene.near, scene.far) == (DEFAULT_NEAR, DEFAULT_FAR) == (1.0, 100.0)
    assert scene.masks is None and scene.background is None and "mesh" not in scene.meta


def test_bbox_holds_the_frusta_between_near_and_far(tmp_path):
    cam = _fixture(tmp_path)
    scene = load_re10k(tmp_path, near=0.5, far=3.0)
    assert (scene.near, scene.far) == (0.5, 3.0) and scene.meta["bounds_source"] == "given"
    corners = np.array([[0.0, 0.0], [W, 0.0], [0.0, H], [W, H], [W / 2, H / 2]])
    for i in range(scene.n_views):
        o, d = _oracle_rays(cam, i, corners)
        for t in (0.5, 3.0):
            p = o + t * d
            assert np.all(p >= scene.bbox[0] - 1e-9) and np.all(p <= scene.bbox[1] + 1e-9)
    with pytest.raises(ValueError, match="near < far"):
        load_re10k(tmp_path, near=2.0, far=1.0)


def test_load_scene_bounds_reach_re10k_only(tmp_path):
    _fixture(tmp_path / "seq")
    scene = load_scene(tmp_path / "seq", bounds=[0.5, 3.0])  # as a run's config.json stores them
    assert (scene.near, scene.far) == (0.5, 3.0) and scene.meta["bounds_source"] == "given"
    with pytest.raises(ValueError, match="two numbers"):
        load_scene(tmp_path / "seq", bounds=(1.0,))
    llff = write_scene(make_scene("forward", width=8, height=8, views=3, test_views=1), "llff", tmp_path / "llff")
    with pytest.raises(ValueError, match="bounds are for RE10K"):
        load_scene(llff, bounds=(0.5, 3.0))


def test_downsample_scales_intrinsics_and_averages_frames(tmp_path):
    cam = _fixture(tmp_path)
    scene = load_scene(tmp_path, downsample=2)
    assert (scene.height, scene.width) == (H // 2, W // 2)
    ref = cam["images"][4].astype(np.float64).reshape(H // 2, 2, W // 2, 2, 3).mean((1, 3)) / 255.0
    np.testing.assert_allclose(scene.images[4], ref, atol=1e-6)
    uv = np.array([[0.5, 0.5], [2.5, 1.5]])
    o, d = scene.rays(4, uv)
    np.testing.assert_allclose(d, _oracle_rays(cam, 4, uv, k=2)[1], atol=1e-9)


def test_rgba_frames_are_composited(tmp_path):
    _fixture(tmp_path, n=12)
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[..., 0] = 255
    rgba[..., 3] = 0
    rgba[0, 0, 3] = 255
    iio.imwrite(tmp_path / "frames" / f"{1000000}.png", rgba)
    white = load_scene(tmp_path)
    black = load_scene(tmp_path, white_background=False)
    np.testing.assert_allclose(white.images[0, 1, 1], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(black.images[0, 1, 1], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(black.images[0, 0, 0], [1.0, 0.0, 0.0])
    assert white.masks.shape == (12, H, W) and white.masks[0, 1, 1] == 0.0 and white.masks[1].min() == 1.0


# ----------------------------------------------------------------------------- protocol


@pytest.fixture(scope="module")
def long_sequence(tmp_path_factory):
    root = tmp_path_factory.mktemp("re10k_long")
    _fixture(root, n=35, seed=1)
    return root


def test_protocol_default_and_views(long_sequence):
    test = [i for i in range(31) if i not in (0, 10, 20, 30)]
    scene = load_scene(long_sequence)
    np.testing.assert_array_equal(scene.train_ids, [0, 10, 20, 30])
    np.testing.assert_array_equal(scene.test_ids, test)
    np.testing.assert_array_equal(scene.val_ids, test)
    for n, train in ((2, [0, 10]), (3, [0, 10, 20]), (4, [0, 10, 20, 30])):
        s = load_scene(long_sequence, views=n)
        np.testing.assert_array_equal(s.train_ids, train)
        np.testing.assert_array_equal(s.test_ids, test)  # the same test frames for every n
    with pytest.raises(SceneFormatError, match="asked for 5 training views but only 4 exist") as e:
        load_scene(long_sequence, views=5)
    assert e.value.path.suffix == ".txt"


def test_protocol_explicit_ids(long_sequence):
    s = load_scene(long_sequence, train_ids=[5, 25, 15], views=2)
    np.testing.assert_array_equal(s.train_ids, [5, 25])
    np.testing.assert_array_equal(s.test_ids, [i for i in range(5, 26) if i not in (5, 15, 25)])
    s = load_scene(long_sequence, test_ids=[20, 33])
    np.testing.assert_array_equal(s.train_ids, [0, 10, 30])
    np.testing.assert_array_equal(s.test_ids, [20, 33])
    with pytest.raises(SceneFormatError, match="train id 35 is out of range"):
        load_scene(long_sequence, train_ids=[0, 35])


def test_protocol_short_sequence(tmp_path):
    _fixture(tmp_path, n=14)
    s = load_scene(tmp_path)
    np.testing.assert_array_equal(s.train_ids, [0, 10])
    np.testing.assert_array_equal(s.test_ids, np.arange(1, 10))
    with pytest.raises(SceneFormatError, match="only 2 exist"):
        load_scene(tmp_path, views=3)


def test_protocol_too_short_sequence(tmp_path):
    cam = _fixture(tmp_path, n=4)
    with pytest.raises(SceneFormatError, match="has 4 frames and the 0/10/20/30 protocol needs at least 11") as e:
        load_scene(tmp_path)
    assert e.value.path == cam["camera"]
    s = load_scene(tmp_path, train_ids=[0, 3])
    np.testing.assert_array_equal(s.test_ids, [1, 2])


# ----------------------------------------------------------------------------- bad input


def _edit_line(cam, lineno: int, fn):
    lines = list(cam["lines"])
    lines[lineno - 1] = fn(lines[lineno - 1])
    cam["camera"].write_text("\n".join(lines) + "\n")


def _set_field(j: int, value: str):
    def fn(line):
        f = line.split()
        f[j - 1] = value
        return " ".join(f)
    return fn


def _skew(line):
    f = line.split()
    f[7] = repr(float(f[7]) + 0.1)  # r11
    return " ".join(f)


def _case_no_camera(root, cam):
    cam["camera"].unlink()
    return root, "no RE10K camera file"


def _case_several(root, cam):
    (root / "notes.txt").write_text("hello\n")
    return root, "holds 2 .txt files (0a1b2c3d4e5f6789.txt, notes.txt)"


def _case_field_count(root, cam):
    _edit_line(cam, 4, lambda ln: ln + " 1.0")
    return cam["camera"], "line 4 has 20 fields, expected 19"


def _case_non_numeric(root, cam):
    _edit_line(cam, 3, _set_field(9, "abc"))
    return cam["camera"], "line 3, field 9: 'abc' is not a number"


def _case_bad_timestamp(root, cam):
    _edit_line(cam, 2, _set_field(1, "12.5"))
    return cam["camera"], "line 2: timestamp '12.5' is not an integer"


def _case_non_finite(root, cam):
    _edit_line(cam, 5, _set_field(11, "nan"))
    return cam["camera"], "line 5, field 11: non-finite value nan"


def _case_not_orthonormal(root, cam):
    _edit_line(cam, 6, _skew)
    return cam["camera"], "world-to-camera rotation of line 6 is not orthonormal"


def _case_reflection(root, cam):
    _edit_line(cam, 2, lambda ln: " ".join(ln.split()[:7] + [repr(-float(x)) for x in ln.split()[7:]]))
    return cam["camera"], "world-to-camera rotation of line 2 is a reflection"


def _case_focal(root, cam):
    _edit_line(cam, 3, _set_field(2, "0"))
    return cam["camera"], "line 3: focal lengths (fx, fy) = (0,"


def _case_duplicate(root, cam):
    _edit_line(cam, 4, _set_field(1, cam["lines"][2].split()[0]))
    return cam["camera"], f"line 4: timestamp {1000000 + STEP} appears twice"


def _case_no_url(root, cam):
    cam["camera"].write_text("\n".join(cam["lines"][1:]) + "\n")
    return cam["camera"], "line 1 must be the video URL but holds 19 numbers"


def _case_no_frames_lines(root, cam):
    cam["camera"].write_text(cam["lines"][0] + "\n")
    return cam["camera"], "holds no frame lines after the URL line"


def _case_missing_frame(root, cam):
    ts = 1000000 + 7 * STEP
    (root / "frames" / f"{ts}.png").unlink()
    return root / "frames" / f"{ts}.png", f"missing frame image for timestamp {ts} of 0a1b2c3d4e5f6789.txt"


def _case_size(root, cam):
    f = root / "frames" / f"{1000000 + 2 * STEP}.png"
    iio.imwrite(f, np.zeros((H, W + 2, 3), np.uint8))
    return f, f"image size {W + 2}x{H} (WxH) differs from {W}x{H} of {1000000}.png"


def _case_corrupt_frame(root, cam):
    f = root / "frames" / f"{1000000 + STEP}.png"
    f.write_bytes(b"not a png")
    return f, "cannot be read as an image"


def _case_no_frames_dir(root, cam):
    for p in (root / "frames").iterdir():
        p.unlink()
    (root / "frames").rmdir()
    return root / "frames", "missing frame folder frames/"


CASES = [_case_no_camera, _case_several, _case_field_count, _case_non_numeric, _case_bad_timestamp,
         _case_non_finite, _case_not_orthonormal, _case_reflection, _case_focal, _case_duplicate, _case_no_url,
         _case_no_frames_lines, _case_missing_frame, _case_size, _case_corrupt_frame, _case_no_frames_dir]


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.__name__[6:])
def test_bad_input_names_the_file_and_fault(tmp_path, case):
    cam = _fixture(tmp_path)
    path, problem = case(tmp_path, cam)
    with pytest.raises(SceneFormatError) as e:
        load_scene(tmp_path, fmt="re10k")
    assert e.value.path == path
    assert problem in e.value.problem, e.value.problem


def test_detection(tmp_path):
    cam = _fixture(tmp_path / "seq")
    assert looks_like_re10k(tmp_path / "seq")
    cam["camera"].rename(tmp_path / "seq" / "cams.dat")
    (tmp_path / "seq" / "README.txt").write_text("frames of my holiday\nnot numbers\n")
    assert not looks_like_re10k(tmp_path / "seq")
    with pytest.raises(SceneFormatError, match=r"no known scene format: .*frames/ \+ <sequence_id>.txt \(re10k\)"):
        detect_format(tmp_path / "seq")
    (tmp_path / "seq" / "poses_bounds.npy").write_bytes(b"")
    assert detect_format(tmp_path / "seq") == "llff"  # a marker file wins over the RE10K guess


def test_ndc_is_refused(tmp_path):
    _fixture(tmp_path)
    with pytest.raises(ValueError, match="ndc=True"):
        load_scene(tmp_path, ndc=True)


# ----------------------------------------------------------------------------- synthetic round trip


@pytest.fixture(scope="module")
def forward32(tmp_path_factory):
    scene = make_scene("forward", width=16, height=12, views=32)
    out = write_scene(scene, "re10k", tmp_path_factory.mktemp("forward_re10k"))
    return scene, out


def test_synthetic_writer_layout(forward32):
    scene, out = forward32
    assert sorted(p.name for p in out.iterdir()) == ["forward-0.txt", "frames", "gt_mesh.ply"]
    lines = (out / "forward-0.txt").read_text().splitlines()
    assert lines[0] == "synthetic://frugal_jax/forward/0" and len(lines) == 33
    fields = lines[3].split()
    assert len(fields) == 19 and fields[0] == str(2 * STEP) and fields[5:7] == ["0", "0"]
    np.testing.assert_allclose([float(x) for x in fields[1:5]], [0.9 * 16 / 16, 0.9 * 16 / 12, 0.5, 0.5])
    assert sorted(p.name for p in (out / "frames").iterdir()) == sorted(f"{STEP * i}.png" for i in range(32))
    assert detect_format(out) == "re10k"


def test_synthetic_round_trip(forward32):
    scene, out = forward32
    loaded = load_scene(out)
    assert loaded.n_views == 32 and (loaded.height, loaded.width) == (12, 16)
    for i in range(32):
        o, d = loaded.rays(i)
        o_ref, d_ref = scene.rays(i)
        np.testing.assert_allclose(o, o_ref, atol=1e-5)
        np.testing.assert_allclose(d, d_ref, atol=1e-5)
    assert np.abs(loaded.images - scene.images).max() <= 0.5 / 255 + 1e-6
    np.testing.assert_array_equal(loaded.train_ids, [0, 10, 20, 30])
    np.testing.assert_allclose(loaded.meta["mesh"].vertices, scene.meta["mesh"].vertices, atol=1e-5)
    hits = [o + t[..., None] * d for o, d, t in ((*scene.rays(i), scene.depth[i]) for i in (0, 31))]
    for p in hits:
        assert np.all(p >= loaded.bbox[0]) and np.all(p <= loaded.bbox[1])
