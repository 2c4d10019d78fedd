"""Bad input is refused with a SceneFormatError that names the offending file.

Each case writes a valid tiny scene, breaks one thing, and names the file the
message must mention. The writers are deliberately minimal (8x8 images, a few views).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from frugal_jax import cameras
from frugal_jax.data.errors import SceneFormatError
from frugal_jax.data.load import load_scene

GL = np.diag([1.0, -1.0, -1.0, 1.0])
N = 6


def _img(path: Path, shape=(8, 8, 3), seed=0):
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8))


def blender(root: Path) -> Path:
    """Valid scene: 3 train, 1 val, 2 test RGBA views."""
    poses = cameras.sphere_poses(N, 4.0)
    for split, ids in {"train": [0, 1, 2], "val": [3], "test": [4, 5]}.items():
        frames = [{"file_path": f"./{split}/r_{j}", "transform_matrix": (poses[v] @ GL).tolist()}
                  for j, v in enumerate(ids)]
        for j in range(len(ids)):
            _img(root / f"{split}/r_{j}.png", (8, 8, 4), j)
        (root / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": 0.7, "frames": frames}))
    return root


def llff(root: Path, n: int = 10) -> Path:
    """Valid forward-facing scene with n views."""
    eyes = np.stack([np.linspace(-0.5, 0.5, n), np.zeros(n), np.zeros(n)], -1)
    c2w = np.stack([cameras.look_at(e, (0.0, 0.0, 4.0), up=(0, -1, 0)) for e in eyes])
    mats = np.stack([c2w[:, :3, 1], c2w[:, :3, 0], -c2w[:, :3, 2], c2w[:, :3, 3],
                     np.broadcast_to([8.0, 8.0, 7.0], (n, 3))], -1)
    root.mkdir(parents=True, exist_ok=True)
    np.save(root / "poses_bounds.npy", np.concatenate([mats.reshape(n, 15), np.tile([2.0, 6.0], (n, 1))], 1))
    for i in range(n):
        _img(root / f"images/{i:03d}.png", seed=i)
    return root


def dtu(root: Path) -> Path:
    """Valid IDR-layout scene with N views and masks."""
    K = cameras.intrinsics(7.0, 7.0, 4.0, 4.0)
    cams = {}
    for i, c2w in enumerate(cameras.sphere_poses(N, 3.0)):
        world = np.eye(4)
        world[:3] = K @ np.linalg.inv(c2w)[:3]
        cams[f"world_mat_{i}"], cams[f"scale_mat_{i}"] = world, np.eye(4)
        _img(root / f"image/{i:06d}.png", seed=i)
        _img(root / f"mask/{i:03d}.png", seed=i + 50)
    np.savez(root / "cameras.npz", **cams)
    return root


# ----------------------------------------------------------------------------- corruptions


def _edit_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _edit_npy(path: Path, edit) -> None:
    np.save(path, edit(np.load(path)))


def _edit_npz(path: Path, edit) -> None:
    cams = dict(np.load(path))
    edit(cams)
    np.savez(path, **cams)


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _set(key, value):
    def edit(d):
        d[key] = value
    return edit


def _nan_pose(d):
    d["frames"][1]["transform_matrix"][0][3] = float("nan")


def _inf_pose(d):
    d["frames"][0]["transform_matrix"][2][2] = float("inf")


def _scaled_rotation(d):
    m = np.array(d["frames"][2]["transform_matrix"])
    m[:3, :3] *= 1.01
    d["frames"][2]["transform_matrix"] = m.tolist()


def _reflection(d):
    m = np.array(d["frames"][0]["transform_matrix"])
    m[:3, 0] *= -1
    d["frames"][0]["transform_matrix"] = m.tolist()


def _llff_skew(a):
    a = a.copy()
    a[3, 1] += 0.01  # poses[3][0][1]: one rotation entry (the 'right' column after reorder)
    return a


def _llff_nan(a):
    a = a.copy()
    a[2, 3] = np.nan
    return a


def _llff_negative_near(a):
    a = a.copy()
    a[4, 15] = -1.0
    return a


def _dtu_world(i, value):
    def edit(c):
        c[f"world_mat_{i}"] = value(c[f"world_mat_{i}"])
    return edit


def _drop(key):
    def edit(c):
        del c[key]
    return edit


CASES = {
    # name: (writer, corruption(root), file named in the message, load kwargs)
    "blender-missing-train-json": (blender, lambda r: (r / "transforms_train.json").unlink(),
                                   "transforms_train.json", {"fmt": "blender"}),
    "blender-missing-test-json": (blender, lambda r: (r / "transforms_test.json").unlink(), "transforms_test.json", {}),
    "blender-unparseable-json": (blender, lambda r: (r / "transforms_val.json").write_text('{"frames": [,]}'),
                                 "transforms_val.json", {}),
    "blender-json-not-object": (blender, lambda r: (r / "transforms_test.json").write_text("[1, 2]"),
                                "transforms_test.json", {}),
    "blender-missing-camera_angle_x": (blender, lambda r: _edit_json(r / "transforms_train.json",
                                                                      lambda d: d.pop("camera_angle_x")),
                                       "transforms_train.json", {}),
    "blender-bad-camera_angle_x": (blender, lambda r: _edit_json(r / "transforms_train.json",
                                                                  _set("camera_angle_x", -1.0)),
                                   "transforms_train.json", {}),
    "blender-missing-frames": (blender, lambda r: _edit_json(r / "transforms_test.json", lambda d: d.pop("frames")),
                               "transforms_test.json", {}),
    "blender-missing-transform_matrix": (blender, lambda r: _edit_json(
        r / "transforms_train.json", lambda d: d["frames"][1].pop("transform_matrix")), "transforms_train.json", {}),
    "blender-missing-file_path": (blender, lambda r: _edit_json(
        r / "transforms_train.json", lambda d: d["frames"][0].pop("file_path")), "transforms_train.json", {}),
    "blender-missing-image": (blender, lambda r: (r / "train/r_1.png").unlink(), "r_1.png", {}),
    "blender-corrupt-png": (blender, lambda r: (r / "test/r_0.png").write_bytes(b"\x89PNG\r\n\x1a\ngarbage"),
                            "r_0.png", {}),
    "blender-truncated-png": (blender, lambda r: _truncate(r / "val/r_0.png"), "r_0.png", {}),
    "blender-mismatched-size": (blender, lambda r: _img(r / "train/r_2.png", (8, 6, 4)), "r_2.png", {}),
    "blender-grey-image": (blender, lambda r: _img(r / "train/r_1.png", (8, 8)), "r_1.png", {}),
    "blender-two-channel-image": (blender, lambda r: _img(r / "test/r_1.png", (8, 8, 2)), "r_1.png", {}),
    "blender-nan-pose": (blender, lambda r: _edit_json(r / "transforms_train.json", _nan_pose),
                         "transforms_train.json", {}),
    "blender-inf-pose": (blender, lambda r: _edit_json(r / "transforms_test.json", _inf_pose),
                         "transforms_test.json", {}),
    "blender-non-orthonormal": (blender, lambda r: _edit_json(r / "transforms_train.json", _scaled_rotation),
                                "transforms_train.json", {}),
    "blender-reflection": (blender, lambda r: _edit_json(r / "transforms_val.json", _reflection),
                           "transforms_val.json", {}),
    "blender-matrix-shape": (blender, lambda r: _edit_json(
        r / "transforms_train.json", lambda d: d["frames"][0].__setitem__("transform_matrix", [[1, 0], [0, 1]])),
        "transforms_train.json", {}),
    "blender-too-many-views": (blender, lambda r: None, "transforms_train.json", {"views": 4}),
    "blender-empty-test-split": (blender, lambda r: _edit_json(r / "transforms_test.json", _set("frames", [])),
                                 "transforms_test.json", {}),
    "blender-corrupt-depth": (blender, lambda r: (r / "train/r_0_depth.exr").write_bytes(b"nope"),
                              "r_0_depth.exr", {}),
    "llff-missing-npy": (llff, lambda r: (r / "poses_bounds.npy").unlink(), "poses_bounds.npy", {"fmt": "llff"}),
    "llff-corrupt-npy": (llff, lambda r: (r / "poses_bounds.npy").write_bytes(b"\x93NUMPY garbage"),
                         "poses_bounds.npy", {}),
    "llff-wrong-shape": (llff, lambda r: _edit_npy(r / "poses_bounds.npy", lambda a: a[:, :15]),
                         "poses_bounds.npy", {}),
    "llff-no-poses": (llff, lambda r: _edit_npy(r / "poses_bounds.npy", lambda a: a[:0]), "poses_bounds.npy", {}),
    "llff-nan-pose": (llff, lambda r: _edit_npy(r / "poses_bounds.npy", _llff_nan), "poses_bounds.npy", {}),
    "llff-non-orthonormal": (llff, lambda r: _edit_npy(r / "poses_bounds.npy", _llff_skew), "poses_bounds.npy", {}),
    "llff-bad-bounds": (llff, lambda r: _edit_npy(r / "poses_bounds.npy", _llff_negative_near),
                        "poses_bounds.npy", {}),
    "llff-missing-images-folder": (llff, lambda r: shutil.rmtree(r / "images"), "images", {}),
    "llff-image-count": (llff, lambda r: (r / "images/004.png").unlink(), "images", {}),
    "llff-corrupt-png": (llff, lambda r: (r / "images/003.png").write_bytes(b"junk"), "003.png", {}),
    "llff-truncated-png": (llff, lambda r: _truncate(r / "images/007.png"), "007.png", {}),
    "llff-mismatched-size": (llff, lambda r: _img(r / "images/005.png", (8, 9, 3)), "005.png", {}),
    "llff-grey-image": (llff, lambda r: _img(r / "images/001.png", (8, 8)), "001.png", {}),
    "llff-too-many-views": (llff, lambda r: None, "poses_bounds.npy", {"views": 9}),
    "llff-empty-train-split": (lambda r: llff(r, n=1), lambda r: None, "poses_bounds.npy", {}),
    "dtu-missing-npz": (dtu, lambda r: (r / "cameras.npz").unlink(), "cameras.npz", {"fmt": "dtu"}),
    "dtu-corrupt-npz": (dtu, lambda r: (r / "cameras.npz").write_bytes(b"PK\x03\x04 broken"), "cameras.npz", {}),
    "dtu-world-mat-shape": (dtu, lambda r: _edit_npz(r / "cameras.npz", _dtu_world(2, lambda m: m[:3])),
                            "cameras.npz", {}),
    "dtu-nan-world-mat": (dtu, lambda r: _edit_npz(r / "cameras.npz", _dtu_world(1, lambda m: m * np.nan)),
                          "cameras.npz", {}),
    "dtu-singular-world-mat": (dtu, lambda r: _edit_npz(r / "cameras.npz", _dtu_world(0, lambda m: m * [1, 1, 0, 1])),
                               "cameras.npz", {}),
    "dtu-missing-scale-mat": (dtu, lambda r: _edit_npz(r / "cameras.npz", _drop("scale_mat_3")), "cameras.npz", {}),
    "dtu-camera-count": (dtu, lambda r: _edit_npz(r / "cameras.npz", _drop("world_mat_5")), "cameras.npz", {}),
    "dtu-mask-count": (dtu, lambda r: (r / "mask/002.png").unlink(), "mask", {}),
    "dtu-mask-size": (dtu, lambda r: _img(r / "mask/004.png", (4, 8, 3)), "004.png", {}),
    "dtu-missing-image-folder": (dtu, lambda r: shutil.rmtree(r / "image"), "image", {}),
    "dtu-corrupt-png": (dtu, lambda r: (r / "image/000001.png").write_bytes(b""), "000001.png", {}),
    "dtu-mismatched-size": (dtu, lambda r: _img(r / "image/000003.png", (7, 8, 3)), "000003.png", {}),
    "dtu-grey-image": (dtu, lambda r: _img(r / "image/000002.png", (8, 8)), "000002.png", {}),
    "dtu-too-many-views": (dtu, lambda r: None, "cameras.npz", {"views": 6}),
    "dtu-explicit-ids-out-of-range": (dtu, lambda r: None, "cameras.npz", {"train_ids": [0, 9]}),
    "dtu-empty-test-split": (dtu, lambda r: None, "cameras.npz", {"train_ids": list(range(N))}),
    "unknown-folder": (lambda r: r.mkdir(parents=True, exist_ok=True) or r, lambda r: None, "scene", {}),
    "missing-folder": (lambda r: r, lambda r: None, "scene", {}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_names_the_file(tmp_path, case):
    write, corrupt, filename, kwargs = CASES[case]
    root = write(tmp_path / "scene")
    corrupt(root)
    with pytest.raises(SceneFormatError) as info:
        load_scene(root, **kwargs)
    err = info.value
    assert filename in str(err), f"{filename!r} not named in: {err}"
    assert filename in str(err.path), f"error path {err.path} is not {filename!r}"
    assert err.problem and err.problem in str(err)


def test_valid_fixtures_load(tmp_path):
    """The writers above make loadable scenes, so every failure above is the corruption's doing."""
    assert load_scene(blender(tmp_path / "b")).n_views == N
    assert load_scene(llff(tmp_path / "l")).n_views == 10
    assert load_scene(dtu(tmp_path / "d")).n_views == N
