"""NeRF-synthetic ("Blender") scenes: transforms_{train,val,test}.json plus RGBA PNGs.

Format (Mildenhall et al. 2020): each json holds ``camera_angle_x`` (horizontal
field of view, radians) and ``frames``, a list of ``{"file_path": "./train/r_0",
"transform_matrix": 4x4}``. ``file_path`` is relative to the scene folder and
usually has no extension (".png" is appended). Poses are camera-to-world with
OpenGL axes; they are converted to OpenCV axes (:func:`cameras.opengl_to_opencv`).

Intrinsics: ``fx = fy = 0.5 W / tan(0.5 camera_angle_x)``, ``cx = W / 2``,
``cy = H / 2`` (``camera_angle_y``, when present, sets ``fy``). Bounds follow
TensoRF's Blender defaults: near 2, far 6, box [-1.5, 1.5]^3. An optional
``<file_path>_depth.exr`` next to an image is read as ray-distance depth, and an
optional ``gt_mesh.ply`` in the folder into ``meta["mesh"]``. Monocular depth
``<file_path>.depth.npy`` / ``.depth.exr`` (all frames or none) is read into
``Scene.mono_depth`` (see :func:`frugal_jax.data._checks.read_mono_depths`).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from .. import cameras
from . import _checks as ck
from .errors import SceneFormatError
from .scene import Scene

SPLITS = ("train", "val", "test")
NEAR, FAR = 2.0, 6.0
BBOX = np.array([[-1.5, -1.5, -1.5], [1.5, 1.5, 1.5]])


@dataclasses.dataclass(frozen=True)
class _Frame:
    """One frame entry, checked but not yet read."""

    split: str
    json_path: Path
    image: Path
    depth: Path | None
    c2w_gl: np.ndarray  # (4, 4) OpenGL axes
    angle_x: float
    angle_y: float | None


def _split_path(root: Path, split: str) -> Path:
    return root / f"transforms_{split}.json"


def _angle(meta: dict, key: str, path: Path, required: bool) -> float | None:
    """A field-of-view entry in radians, checked to lie in (0, pi)."""
    if key not in meta and not required:
        return None
    value = ck.require_key(meta, key, path)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < float(value) < np.pi:
        raise SceneFormatError(path, f"'{key}' must be an angle in (0, pi) radians, found {value!r}")
    return float(value)


def _image_paths(root: Path, file_path, json_path: Path, i: int) -> tuple[Path, Path | None]:
    """Image file of a frame (``file_path`` + ".png" unless it has an image suffix) and its depth EXR, if any."""
    if not isinstance(file_path, str) or not file_path:
        raise SceneFormatError(json_path, f"'file_path' of frame {i} must be a non-empty string, found {file_path!r}")
    p = root / file_path
    image = p if p.suffix.lower() in ck.IMAGE_SUFFIXES else p.with_name(p.name + ".png")
    depth = image.with_name(image.stem + "_depth.exr")
    return image, (depth if depth.is_file() else None)


def _frame_pose(frame: dict, json_path: Path, label: str) -> np.ndarray:
    """The (4, 4) transform_matrix of a frame, shape-checked ((3, 4) is completed)."""
    m = ck.require_key(frame, "transform_matrix", json_path, label)
    try:
        m = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise SceneFormatError(json_path, f"'transform_matrix' of {label} is not a numeric matrix") from e
    if m.shape == (3, 4):
        m = cameras.to_homogeneous(m)
    return ck.check_shape(m, (4, 4), json_path, f"'transform_matrix' of {label}")


def _read_split(root: Path, split: str) -> list[_Frame]:
    """Parse and check one transforms json (poses only; no image is read).

    Returns:
        its frames; [] for a missing val json. Train and test jsons must exist.
    """
    path = _split_path(root, split)
    if split == "val" and not path.exists():
        return []
    meta = ck.read_json(path)
    angle_x = _angle(meta, "camera_angle_x", path, required=True)
    angle_y = _angle(meta, "camera_angle_y", path, required=False)
    frames = ck.require_key(meta, "frames", path)
    if not isinstance(frames, list):
        raise SceneFormatError(path, f"'frames' must be a list, found {type(frames).__name__}")
    out, poses, labels = [], [], []
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise SceneFormatError(path, f"frame {i} must be a JSON object")
        label = f"frame {i} ({frame.get('file_path', '?')})"
        image, depth = _image_paths(root, ck.require_key(frame, "file_path", path, f"frame {i}"), path, i)
        poses.append(_frame_pose(frame, path, label))
        labels.append(label)
        out.append(_Frame(split, path, image, depth, poses[-1], angle_x, angle_y))
    if poses:
        poses = np.stack(poses)
        ck.check_finite(poses, path, "transform_matrix")
        ck.check_bottom_row(poses, path, "transform_matrix", labels)
        ck.check_rotations(poses[:, :3, :3], path, "rotation", labels)
    return out


def _read_images(frames: list[_Frame], white_background: bool, k: int):
    """Read, composite and downsample every frame's image (and depth).

    Returns:
        images (N, h, w, 3) float32, masks (N, h, w) or None, depth (N, h, w) or None,
        whether any image had alpha, and the full-resolution (H, W).
    """
    bg = np.ones(3, np.float32) if white_background else np.zeros(3, np.float32)
    for f in frames:  # cheap existence check before decoding anything
        if not f.image.is_file():
            raise SceneFormatError(f.image, f"missing image file (listed in {f.json_path.name})")
    images, masks, depths, had_alpha, size = [], [], [], False, None
    for f in frames:
        rgba = ck.read_image(f.image, channels=(3, 4))
        size = size or rgba.shape[:2]
        ck.check_image_size(rgba, size, f.image, frames[0].image)
        had_alpha |= rgba.shape[-1] == 4
        rgb, alpha = ck.composite(rgba, bg)
        images.append(ck.area_downsample(rgb, k))
        masks.append(ck.area_downsample(alpha, k))
        depths.append(_read_depth(f, size, k))
    any_depth = any(d is not None for d in depths)
    depth = None
    if any_depth:
        h, w = images[0].shape[:2]
        depth = np.stack([np.zeros((h, w), np.float32) if d is None else d for d in depths])
    return np.stack(images), (np.stack(masks) if had_alpha else None), depth, had_alpha, size


def _read_depth(frame: _Frame, size, k: int) -> np.ndarray | None:
    """The frame's depth EXR at the image's size, downsampled, or None if it has none."""
    if frame.depth is None:
        return None
    d = ck.read_exr_depth(frame.depth)
    if d.shape != tuple(size):
        raise SceneFormatError(frame.depth, f"depth size {d.shape[1]}x{d.shape[0]} (WxH) differs from its image's "
                                            f"{size[1]}x{size[0]}")
    return ck.downsample_depth(d, k)


def _intrinsics(frames: list[_Frame], size, k: int) -> np.ndarray:
    """(N, 3, 3) intrinsics from each split's field of view, scaled for downsampling by k."""
    h, w = size
    K = []
    for f in frames:
        fx = cameras.focal_from_fov(w, f.angle_x)
        fy = fx if f.angle_y is None else cameras.focal_from_fov(h, f.angle_y)
        K.append(cameras.intrinsics(fx, fy, 0.5 * w, 0.5 * h))
    return ck.scale_intrinsics(np.stack(K), 1.0 / k, 1.0 / k)


def resolve_splits(root: Path, n_frames: int, split_ids: dict, train_ids, test_ids, views):
    """Train and test view ids: explicit ids if given, else the split files', then ``views`` of the training ones.

    Shared by the Blender and D-NeRF loaders (same split files).
    """
    train = ck.explicit_ids(train_ids, n_frames, root, "train")
    test = ck.explicit_ids(test_ids, n_frames, root, "test")
    train = split_ids["train"] if train is None else train
    test = split_ids["test"] if test is None else test
    ck.check_nonempty(train, _split_path(root, "train"), "train")
    ck.check_nonempty(test, _split_path(root, "test"), "test")
    train = ck.select_views(train, views, _split_path(root, "train"), ordered=train_ids is not None)
    return train, test


def load_blender(root, *, views=None, downsample=None, white_background: bool = True,
                 train_ids=None, test_ids=None) -> Scene:
    """Load a Blender-format scene.

    Args:
        root: folder holding transforms_{train,val,test}.json (val is optional).
        views: keep this many training views, spread uniformly over the train split
            (the first ``views`` of an explicit ``train_ids`` list).
        downsample: integer factor; images are area-averaged and K scaled.
        white_background: composite RGBA on white (else black).
        train_ids, test_ids: explicit view ids (into the train+val+test order) replacing the json splits.

    Returns:
        a :class:`Scene` with views ordered train, val, test.
    """
    root = Path(root)
    k = ck.check_downsample(downsample, root)
    per_split = {s: _read_split(root, s) for s in SPLITS}
    frames = [f for s in SPLITS for f in per_split[s]]
    offsets = np.cumsum([0] + [len(per_split[s]) for s in SPLITS])
    split_ids = {s: np.arange(offsets[i], offsets[i + 1]) for i, s in enumerate(SPLITS)}
    train, test = resolve_splits(root, len(frames), split_ids, train_ids, test_ids, views)

    images, masks, depth, had_alpha, size = _read_images(frames, white_background, k)
    mono = ck.read_mono_depths([f.image for f in frames], size, k)
    c2w = cameras.opengl_to_opencv(np.stack([f.c2w_gl for f in frames]))
    meta = {"files": [os.path.relpath(f.image, root) for f in frames], "downsample": k,
            "splits": {s: split_ids[s] for s in SPLITS}}
    mesh = ck.read_gt_mesh(root)  # the file's frame is the loaded frame
    if mesh is not None:
        meta["mesh"] = mesh
    return Scene(
        images=images, intrinsics=_intrinsics(frames, size, k), c2w=c2w, near=NEAR, far=FAR,
        train_ids=train, val_ids=split_ids["val"], test_ids=test, bbox=BBOX.copy(), masks=masks, depth=depth,
        mono_depth=mono, background=(np.full(3, 1.0 if white_background else 0.0, np.float32) if had_alpha else None),
        ndc=False, name=root.resolve().name, fmt="blender", path=root, meta=meta,
    )
