"""TransientNeRF's simulated lidar layout (also read by Transientangelo): writer and loader.

Layout (anaghmalik/TransientNeRF ``loaders/loader_synthetic.py``, ``loaders/README.md``, ``eval.py``):

* ``transforms_train_v{k}.json`` (k = 2, 3, 5 in the release: the few training views) and
  ``transforms_test.json`` (the release names it ``transforms_test_final.json``; both are read):
  ``{"camera_angle_x", "frames": [{"file_path": "./train/r_12", "transform_matrix": 4x4}]}``,
  camera-to-world in OpenGL / Blender axes. The number after the last ``_`` of ``file_path``
  names the files.
* ``<split>/<split>_NNN.h5`` (NNN that number, 3 digits), dataset ``data`` of shape (H, W, T, 4):
  RGB transients plus a 4th channel (the renderer's RGBA alpha), which TransientNeRF's and
  Transientangelo's loaders drop (``rgba[..., :3]``), as this one does. A train frame whose file
  is missing is looked up in ``test/test_NNN.h5`` (TransientNeRF's fallback). Negative values are
  clipped to 0 (as both loaders do); a view whose transient is then all zeros (empty) is refused.
* ``test/test_NNN_depth_gt.npy`` (or ``.h5``, dataset ``data``): (H, W, 3) first-hit points in the
  Mitsuba frame ``F p`` with ``F = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]`` (``eval.py``'s ``ax_flip``);
  depth = ``|pos - F c|``, ``c`` the camera centre. Non-finite points read as depth 0 (unknown).
* Intrinsics: ``f = 0.5 W / tan(0.5 camera_angle_x)``, principal point at the image centre, rays
  through pixel centres. Time axis: bin ``k`` at path length ``t0 + k * exposure_time`` (c = 1,
  metres); the release has no time keys (its configs give ``exposure_time`` 0.01, t0 0, 1200 bins),
  so this writer adds ``exposure_time``, ``t0``, ``tfilter_sigma`` (bins) and ``rfilter_sigma``
  (pixels) to the jsons, and the loader defaults to 0.01 / 0 / None / None without them.

Images are the transients summed over bins (no PNGs are written or read). Values are kept raw
(TransientNeRF's loader divides by the max over the loaded views; ``meta["transient_max"]`` holds it).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from .. import cameras
from . import _checks as ck
from .blender import _angle, _frame_pose
from .errors import SceneFormatError
from .gt_mesh import write_gt_mesh
from .scene import Scene

TRAIN_PATTERN = re.compile(r"^transforms_train_v(\d+)\.json$")
TEST_JSONS = ("transforms_test.json", "transforms_test_final.json")
FEW_VIEWS = (2, 3, 5)  # the released training subsets
EXPOSURE_TIME, T0 = 0.01, 0.0  # TransientNeRF's simulated time axis (path length per bin, start)
NEAR, FAR = 2.0, 6.0
BBOX = np.array([[-1.5, -1.5, -1.5], [1.5, 1.5, 1.5]])
#: Mitsuba's y-up frame of the GT points from the json's z-up world frame (eval.py's ax_flip).
AX_FLIP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


# ----------------------------------------------------------------------------- detection


def train_jsons(root: Path) -> dict[int, Path]:
    """``{k: path}`` of the ``transforms_train_v{k}.json`` files in ``root``."""
    out = {}
    for p in Path(root).iterdir():
        m = TRAIN_PATTERN.match(p.name)
        if m and p.is_file():
            out[int(m.group(1))] = p
    return out


def test_json(root: Path) -> Path | None:
    """The test json of ``root`` (``transforms_test.json`` first), or None."""
    return next((Path(root) / n for n in TEST_JSONS if (Path(root) / n).is_file()), None)


def looks_like_transient(root: Path) -> bool:
    """A folder with a ``transforms_train_v{k}.json`` and a test json."""
    root = Path(root)
    return root.is_dir() and bool(train_jsons(root)) and test_json(root) is not None


# ----------------------------------------------------------------------------- writer


def _check_writable(scene) -> np.ndarray:
    """The scene's (N, H, W, T, 3) transients, after checking one centred square-pixel focal length."""
    tr = scene.meta.get("transients") if isinstance(scene.meta, dict) else None
    if tr is None or np.ndim(tr) != 5 or np.shape(tr)[-1] != 3 or np.shape(tr)[0] != scene.n_views:
        raise ValueError("write_transient_scene needs scene.meta['transients'] of shape (N, H, W, T, 3)")
    K = np.asarray(scene.intrinsics, dtype=np.float64)
    f = K[:, 0, 0]
    if not (np.allclose(K[:, 1, 1], f, rtol=1e-6) and np.allclose(f, f[0], rtol=1e-9)):
        raise ValueError("the transient layout has one camera_angle_x: views need one shared fx == fy")
    if not (np.allclose(K[:, 0, 2], 0.5 * scene.width) and np.allclose(K[:, 1, 2], 0.5 * scene.height)):
        raise ValueError("the transient layout needs the principal point at the image centre")
    return np.asarray(tr, dtype=np.float32)


def _gt_points(scene, i: int) -> np.ndarray:
    """(H, W, 3) float64 pixel-centre hit points of view i in Mitsuba's frame; the camera centre on misses."""
    o, d = scene.rays(i)
    depth = np.asarray(scene.depth[i], dtype=np.float64)[..., None]
    return (o + depth * d) @ AX_FLIP.T  # depth 0 gives the camera centre: depth 0 again on load


def _json_doc(scene, frames: list, angle_x: float) -> dict:
    meta = scene.meta
    return {"camera_angle_x": angle_x, "exposure_time": float(meta.get("bin_width", EXPOSURE_TIME)),
            "t0": float(meta.get("t0", T0)), "tfilter_sigma": meta.get("sigma_bins"),
            "rfilter_sigma": meta.get("rfilter_sigma"), "near": float(scene.near), "far": float(scene.far),
            "frames": frames}


def _write_view(scene, transients, i: int, split: str, j: int, out_dir: Path) -> dict:
    """Write view i as ``<split>/<split>_{j:03d}.h5`` (+ GT points); return its json frame."""
    import h5py

    folder = out_dir / split
    folder.mkdir(parents=True, exist_ok=True)
    alpha = scene.meta.get("transient_alpha")
    a = np.zeros(transients.shape[1:4], np.float32) if alpha is None else np.asarray(alpha[i], np.float32)
    with h5py.File(folder / f"{split}_{j:03d}.h5", "w") as f:
        f.create_dataset("data", data=np.concatenate([transients[i], a[..., None]], axis=-1))
    if scene.depth is not None:
        np.save(folder / f"{split}_{j:03d}_depth_gt.npy", _gt_points(scene, i))
    gl = cameras.opengl_to_opencv(np.asarray(scene.c2w[i], dtype=np.float64))
    return {"file_path": f"./{split}/r_{j}", "transform_matrix": gl.tolist()}


def write_transient_scene(scene, out_dir) -> Path:
    """Write a scene with ``meta["transients"]`` in TransientNeRF's simulated layout (see module docs).

    Every training view gets ``train/train_NNN.h5`` (NNN its rank in ``train_ids``);
    ``transforms_train_v{k}.json`` lists k of them (uniformly spread) for k in 2, 3, 5 below the
    number of training views, and all of them for k = that number. Test views go to ``test/`` and
    ``transforms_test.json``; the GT mesh (``meta["mesh"]``) to ``gt_mesh.ply``.

    Returns:
        ``out_dir``.
    """
    out_dir = Path(out_dir)
    transients = _check_writable(scene)
    angle_x = float(2.0 * np.arctan(0.5 * scene.width / scene.intrinsics[0][0, 0]))
    out_dir.mkdir(parents=True, exist_ok=True)
    train = np.asarray(scene.train_ids, dtype=np.int64)
    frames = [_write_view(scene, transients, int(i), "train", j, out_dir) for j, i in enumerate(train)]
    for k in sorted({k for k in FEW_VIEWS if k < len(train)} | {len(train)}):
        pick = ck.uniform_view_indices(len(train), k)
        doc = _json_doc(scene, [frames[p] for p in pick], angle_x)
        (out_dir / f"transforms_train_v{k}.json").write_text(json.dumps(doc, indent=2))
    test = [_write_view(scene, transients, int(i), "test", j, out_dir) for j, i in enumerate(scene.test_ids)]
    (out_dir / TEST_JSONS[0]).write_text(json.dumps(_json_doc(scene, test, angle_x), indent=2))
    write_gt_mesh(scene, out_dir)
    return out_dir


# ----------------------------------------------------------------------------- loader


def _frames(path: Path) -> tuple[dict, list[dict]]:
    """A transforms json and its non-empty list of frames."""
    doc = ck.read_json(path)
    frames = ck.require_key(doc, "frames", path)
    if not isinstance(frames, list):
        raise SceneFormatError(path, f"'frames' must be a list, found {type(frames).__name__}")
    if not frames:
        raise SceneFormatError(path, "'frames' is empty: the json lists no views")
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict):
            raise SceneFormatError(path, f"frame {i} must be a JSON object")
    return doc, frames


def _frame_number(frame: dict, path: Path, i: int) -> int:
    """The file number of a frame: the integer after the last '_' of its ``file_path``."""
    fp = ck.require_key(frame, "file_path", path, f"frame {i}")
    tail = fp.rsplit("_", 1)[-1] if isinstance(fp, str) else ""
    if not tail.isdigit():
        raise SceneFormatError(path, f"'file_path' of frame {i} must end in _<number> (as ./train/r_12), "
                                     f"found {fp!r}")
    return int(tail)


def _poses(frames: list[dict], path: Path) -> np.ndarray:
    """(N, 4, 4) OpenGL-axes poses of a json's frames, checked."""
    labels = [f"frame {i} ({fr.get('file_path', '?')})" for i, fr in enumerate(frames)]
    poses = np.stack([_frame_pose(fr, path, lab) for fr, lab in zip(frames, labels)])
    ck.check_finite(poses, path, "transform_matrix")
    ck.check_bottom_row(poses, path, "transform_matrix", labels)
    ck.check_rotations(poses[:, :3, :3], path, "rotation", labels)
    return poses


def _transient_file(root: Path, split: str, number: int, json_path: Path) -> Path:
    """``<split>/<split>_NNN.h5``, else ``test/test_NNN.h5``; refused when neither exists."""
    first = root / split / f"{split}_{number:03d}.h5"
    for p in (first, root / "test" / f"test_{number:03d}.h5"):
        if p.is_file():
            return p
    raise SceneFormatError(first, f"missing transient file (frame ./{split}/r_{number} of {json_path.name}"
                                  + ("" if split == "test" else f"; test/test_{number:03d}.h5 is missing too") + ")")


def _read_h5(path: Path, what: str) -> np.ndarray:
    """The ``data`` dataset of an HDF5 file, as a NumPy array."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            if "data" not in f or not isinstance(f["data"], h5py.Dataset):
                raise SceneFormatError(path, f"{what} has no dataset 'data' (found {sorted(f.keys())})")
            return np.asarray(f["data"][()])
    except OSError as e:
        raise SceneFormatError(path, f"cannot be read as an HDF5 file ({e})") from e


def _is_real(arr: np.ndarray) -> bool:
    return arr.dtype != np.bool_ and (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer))


def read_transient(path: Path, size: tuple | None, reference: Path | None) -> np.ndarray:
    """One view's (H, W, T, 3) float32 transient from ``data`` (H, W, T, 3 or 4), checked.

    Args:
        size: the (H, W, T) every view must share (the first view's, ``reference``), or None.
    """
    arr = _read_h5(path, "transient file")
    if arr.ndim != 4 or arr.shape[-1] not in (3, 4) or 0 in arr.shape:
        raise SceneFormatError(path, f"dataset 'data' has shape {arr.shape}, expected (H, W, T, 4) "
                                     "(RGB transients plus the alpha channel)")
    if not _is_real(arr):
        raise SceneFormatError(path, f"dataset 'data' has dtype {arr.dtype}, expected real numbers (float)")
    if size is not None and tuple(arr.shape[:3]) != tuple(size):
        raise SceneFormatError(path, f"transient shape (H, W, T) = {arr.shape[:3]} differs from {tuple(size)} "
                                     f"of {reference.name}")
    rgb = arr[..., :3].astype(np.float32)
    ck.check_finite(rgb, path, "transient")
    rgb = np.maximum(rgb, 0.0)
    if not rgb.any():
        raise SceneFormatError(path, "transient is empty: every bin of every pixel is 0 (no photons recorded)")
    return rgb


def read_gt_depth(path: Path, c2w_gl: np.ndarray, size: tuple) -> np.ndarray:
    """(H, W) float32 ray-distance depth from a ``*_depth_gt`` file of (H, W, 3) Mitsuba-frame points."""
    pos = (ck.read_npy(path) if path.suffix == ".npy" else _read_h5(path, "depth file")).astype(np.float64)
    if pos.shape != tuple(size) + (3,):
        raise SceneFormatError(path, f"GT points have shape {pos.shape}, expected (H, W, 3) = {tuple(size) + (3,)}")
    depth = np.linalg.norm(pos - AX_FLIP @ c2w_gl[:3, 3], axis=-1)
    return np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def _depth_file(root: Path, split: str, number: int) -> Path | None:
    base = root / split / f"{split}_{number:03d}_depth_gt"
    return next((p for p in (base.with_suffix(".npy"), base.with_suffix(".h5")) if p.is_file()), None)


def _pick_train_json(root: Path, views) -> tuple[Path, np.ndarray | None]:
    """The training json for ``views`` and, when it is a larger one, the frames to keep."""
    found = train_jsons(root)
    if not found:
        raise SceneFormatError(root, "no transforms_train_v<k>.json training file")
    if views is not None and views in found:
        return found[views], None
    largest = found[max(found)]
    if views is None:
        return largest, None
    _, frames = _frames(largest)
    return largest, ck.select_views(np.arange(len(frames)), views, largest)


def _split_views(root: Path, split: str, json_path: Path, keep=None) -> dict:
    """Frames, poses, transients and depth of one json."""
    doc, frames = _frames(json_path)
    if keep is not None:
        frames = [frames[int(i)] for i in keep]
    angle_x = _angle(doc, "camera_angle_x", json_path, required=True)
    angle_y = _angle(doc, "camera_angle_y", json_path, required=False)
    poses = _poses(frames, json_path)
    numbers = [_frame_number(fr, json_path, i) for i, fr in enumerate(frames)]
    files = [_transient_file(root, split, n, json_path) for n in numbers]
    return {"doc": doc, "angles": (angle_x, angle_y), "poses": poses, "numbers": numbers, "files": files}


def _read_split(root: Path, split: str, views: dict, size, reference):
    """Transients (list) and depth (list, None per view without a depth file) of one split."""
    transients, depths = [], []
    for n, f, pose in zip(views["numbers"], views["files"], views["poses"]):
        tr = read_transient(f, size, reference)
        size, reference = size or tr.shape[:3], reference or f
        transients.append(tr)
        d = _depth_file(root, split, n)
        depths.append(None if d is None else read_gt_depth(d, pose, tr.shape[:2]))
    return transients, depths, size, reference


def _intrinsics(angles, n: int, height: int, width: int) -> np.ndarray:
    fx = cameras.focal_from_fov(width, angles[0])
    fy = fx if angles[1] is None else cameras.focal_from_fov(height, angles[1])
    return np.broadcast_to(cameras.intrinsics(fx, fy, 0.5 * width, 0.5 * height), (n, 3, 3)).copy()


def _number_or(doc: dict, key: str, default, path: Path, positive: bool = False):
    """An optional numeric json key (None passes through), checked finite (and positive)."""
    v = doc.get(key, default)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or (positive and v <= 0):
        raise SceneFormatError(path, f"'{key}' must be a {'positive' if positive else 'finite'} number, found {v!r}")
    return float(v)


def load_transient(root, *, views: int | None = None) -> Scene:
    """Load TransientNeRF's simulated layout (see module docs) into a Scene, OpenCV axes.

    Args:
        root: the scene folder.
        views: training views: ``transforms_train_v{views}.json`` when it exists, else ``views``
            spread uniformly over the largest training json's frames; None: the largest json.

    Returns:
        a Scene (fmt "transient"; views train then test, val = test) whose images are the
        time-integrated transients (linear, raw scale), depth the GT ray distance (0 where unknown;
        None without depth files), and meta "transients" (N, H, W, T, 3) float32, "bin_width", "t0",
        "n_bins", "sigma_bins", "rfilter_sigma", "transient_max", "files", "mesh" (if gt_mesh.ply).
    """
    root = ck.require_dir(Path(root), "transient scene folder")
    train_path, keep = _pick_train_json(root, views)
    test_path = test_json(root)
    if test_path is None:
        raise SceneFormatError(root / TEST_JSONS[0], "missing test json (transforms_test.json or "
                                                     "transforms_test_final.json)")
    train = _split_views(root, "train", train_path, keep)
    test = _split_views(root, "test", test_path)
    tr_a, d_a, size, ref = _read_split(root, "train", train, None, None)
    tr_b, d_b, size, ref = _read_split(root, "test", test, size, ref)
    transients = np.stack(tr_a + tr_b)
    n, (h, w, t) = transients.shape[0], size
    depths = d_a + d_b
    depth = None if all(d is None for d in depths) else np.stack(
        [np.zeros((h, w), np.float32) if d is None else d for d in depths])
    K = np.concatenate([_intrinsics(train["angles"], len(tr_a), h, w), _intrinsics(test["angles"], len(tr_b), h, w)])
    c2w = cameras.opengl_to_opencv(np.concatenate([train["poses"], test["poses"]]))
    doc = train["doc"]
    meta = {"transients": transients, "n_bins": int(t),
            "bin_width": _number_or(doc, "exposure_time", EXPOSURE_TIME, train_path, positive=True),
            "t0": _number_or(doc, "t0", T0, train_path), "sigma_bins": _number_or(doc, "tfilter_sigma", None, train_path),
            "rfilter_sigma": _number_or(doc, "rfilter_sigma", None, train_path),
            "transient_max": float(transients.max()), "train_json": train_path.name,
            "files": [str(f.relative_to(root)) for f in train["files"] + test["files"]]}
    mesh = ck.read_gt_mesh(root)
    if mesh is not None:
        meta["mesh"] = mesh
    test_ids = np.arange(len(tr_a), n)
    return Scene(images=transients.sum(axis=3), intrinsics=K, c2w=c2w,
                 near=_number_or(doc, "near", NEAR, train_path), far=_number_or(doc, "far", FAR, train_path),
                 train_ids=np.arange(len(tr_a)), val_ids=test_ids.copy(), test_ids=test_ids, bbox=BBOX.copy(),
                 depth=depth, background=np.zeros(3, np.float32), ndc=False, name=root.resolve().name,
                 fmt="transient", path=root, meta=meta)
