"""D-NeRF dynamic scenes: Blender's transforms_{train,val,test}.json with a capture time per frame.

Format (Pumarola et al. 2021): the Blender layout (see :mod:`frugal_jax.data.blender`; RGBA PNGs,
``camera_angle_x``, OpenGL-axes ``transform_matrix``) where every frame also has ``"time"``, a
number in [0, 1] (0 the first, 1 the last moment of the sequence). The camera is monocular: each
frame is one time seen from one pose. Times are read into ``Scene.times`` (float32); a frame
without a time, or with a NaN, non-numeric or out-of-[0, 1] time, is refused naming the json and
the frame.

A frame whose image file was already listed (in this or an earlier split, e.g. a val split that
points at test images) is the same view: it must give the same time and pose, and its split lists
that view's index. Views are ordered train, val, test by first listing. Bounds and box are
Blender's (near 2, far 6, [-1.5, 1.5]^3).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from .. import cameras
from . import _checks as ck
from .blender import BBOX, FAR, NEAR, SPLITS, _intrinsics, _read_images, _read_split, _split_path, resolve_splits
from .errors import SceneFormatError
from .scene import Scene

POSE_TOL = 1e-9  # a frame listed twice must repeat its transform_matrix to this (max abs difference)


def looks_like_dnerf(root) -> bool:
    """Whether ``root/transforms_train.json`` parses and one of its frames has a ``"time"`` key."""
    path = Path(root) / "transforms_train.json"
    if not path.is_file():
        return False
    try:
        with open(path, encoding="utf-8") as f:
            frames = json.load(f).get("frames")
    except (OSError, ValueError, AttributeError):
        return False
    return isinstance(frames, list) and any(isinstance(fr, dict) and "time" in fr for fr in frames)


def frame_time(frame: dict, path: Path, label: str) -> float:
    """The checked ``"time"`` of one frame entry: a finite number in [0, 1].

    Args:
        frame: the frame's JSON object. path: its json file. label: the frame, for messages.
    """
    value = ck.require_key(frame, "time", path, label)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneFormatError(path, f"'time' of {label} must be a number in [0, 1], found {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise SceneFormatError(path, f"'time' of {label} is not finite ({value})")
    if not 0.0 <= value <= 1.0:
        raise SceneFormatError(path, f"'time' of {label} is {value:g}, outside [0, 1]")
    return value


def read_split_times(root: Path, split: str) -> list[float]:
    """Times of every frame of one transforms json, in frame order ([] for a missing val json)."""
    path = _split_path(root, split)
    if split == "val" and not path.exists():
        return []
    frames = ck.require_key(ck.read_json(path), "frames", path)
    return [frame_time(fr, path, f"frame {i} ({fr.get('file_path', '?')})") for i, fr in enumerate(frames)]


def unique_views(per_split: dict, per_split_times: dict):
    """Merge frames listed twice (same image file) into one view.

    Args:
        per_split: {split: [blender frame]}. per_split_times: {split: [time]} (parallel lists).

    Returns:
        the unique frames, their times (V,), and {split: (M,) int64 view ids}.
    """
    frames, times, index, ids = [], [], {}, {}
    for split in SPLITS:
        ids[split] = []
        for i, (fr, t) in enumerate(zip(per_split[split], per_split_times[split])):
            key = os.path.normpath(os.path.abspath(fr.image))
            if key not in index:
                index[key] = len(frames)
                frames.append(fr)
                times.append(t)
            else:
                _check_repeat(frames[index[key]], times[index[key]], fr, t, i)
            ids[split].append(index[key])
    return frames, np.asarray(times, dtype=np.float32), {s: np.asarray(v, dtype=np.int64) for s, v in ids.items()}


def _check_repeat(first, t_first: float, again, t_again: float, i: int) -> None:
    """Refuse a frame that lists an already-listed image with another time or pose."""
    label = f"frame {i} ({again.image.name})"
    where = first.json_path.name
    if t_again != t_first:
        raise SceneFormatError(again.json_path, f"{label} lists {again.image.name} again with time {t_again:g}, but "
                                                f"{where} gives it time {t_first:g}")
    if not np.abs(again.c2w_gl - first.c2w_gl).max() <= POSE_TOL:
        raise SceneFormatError(again.json_path, f"{label} lists {again.image.name} again with another "
                                                f"transform_matrix than {where}")


def load_dnerf(root, *, views=None, downsample=None, white_background: bool = True,
               train_ids=None, test_ids=None) -> Scene:
    """Load a D-NeRF scene.

    Args:
        root: folder holding transforms_{train,val,test}.json (val is optional) whose frames have times.
        views: keep this many training frames, spread uniformly over the train split (in time
            order for D-NeRF's files; the first ``views`` of an explicit ``train_ids`` list).
        downsample: integer factor; images are area-averaged and K scaled.
        white_background: composite RGBA on white (else black).
        train_ids, test_ids: explicit view ids (into the train, val, test view order) replacing the json splits.

    Returns:
        a :class:`Scene` with ``times`` (N,) float32, views ordered train, val, test.
    """
    root = Path(root)
    k = ck.check_downsample(downsample, root)
    per_split = {s: _read_split(root, s) for s in SPLITS}
    per_split_times = {s: read_split_times(root, s) for s in SPLITS}
    frames, times, split_ids = unique_views(per_split, per_split_times)
    train, test = resolve_splits(root, len(frames), split_ids, train_ids, test_ids, views)

    images, masks, depth, had_alpha, size = _read_images(frames, white_background, k)
    mono = ck.read_mono_depths([f.image for f in frames], size, k)
    c2w = cameras.opengl_to_opencv(np.stack([f.c2w_gl for f in frames]))
    meta = {"files": [os.path.relpath(f.image, root) for f in frames], "downsample": k, "splits": split_ids}
    mesh = ck.read_gt_mesh(root)
    if mesh is not None:
        meta["mesh"] = mesh
    return Scene(
        images=images, intrinsics=_intrinsics(frames, size, k), c2w=c2w, near=NEAR, far=FAR,
        train_ids=train, val_ids=split_ids["val"], test_ids=test, bbox=BBOX.copy(), masks=masks, depth=depth,
        mono_depth=mono, background=(np.full(3, 1.0 if white_background else 0.0, np.float32) if had_alpha else None),
        ndc=False, name=root.resolve().name, fmt="dnerf", path=root, meta=meta, times=times,
    )
