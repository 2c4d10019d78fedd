"""DyNeRF (Neural 3D Video) multi-view video scenes: poses_bounds.npy plus one video per camera.

Format (Li et al. 2022, as K-Planes and WavePlanes read it): ``poses_bounds.npy`` is (n_cams, 17) in
LLFF's layout (see :mod:`frugal_jax.data.llff`: a 3x5 [down, right, back, centre, (H, W, focal)]
matrix per camera plus its near / far depth bounds), and ``cam00.mp4``, ``cam01.mp4``, ... hold each
camera's frames, row c of poses_bounds belonging to the c-th video in sorted (numeric) order. All
videos must decode to the same number T of frames of one size.

Every frame of every camera is one view; views are camera-major (view ``c * T + f`` is frame f of
camera c, ``meta["camera_ids"]`` / ``meta["frame_ids"]``) and frame f has time f / (T - 1)
(``Scene.times``; a single frame has time 0). cam00's frames are the test views, the other cameras'
the training views (DyNeRF's protocol). Poses, bounds, NDC and the box follow the LLFF loader
(scaled by the bounds, OpenCV axes, recentred on the average camera; ``meta["scale"]`` and
``meta["recenter"]`` undo it); ``ndc`` defaults to True (forward-facing rigs).

Videos are decoded with ffmpeg (imageio-ffmpeg) to 8-bit RGB. An unreadable or truncated video,
a video count that differs from poses_bounds' rows, or videos of different frame counts or sizes
are refused, naming the file.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from . import _checks as ck
from .errors import SceneFormatError
from .llff import NDC_BBOX, NDC_NEAR, corner_stretch, frustum_box, llff_intrinsics, normalise_poses, read_poses_bounds
from .scene import Scene

VIDEO_NAME = re.compile(r"^cam(\d+)\.mp4$", re.IGNORECASE)


def list_videos(root: Path) -> list[Path]:
    """The ``camNN.mp4`` files of ``root``, sorted by camera number."""
    found = [p for p in Path(root).iterdir() if p.is_file() and VIDEO_NAME.match(p.name)]
    return sorted(found, key=lambda p: (int(VIDEO_NAME.match(p.name).group(1)), p.name))


def looks_like_dynerf(root) -> bool:
    """Whether ``root`` holds ``poses_bounds.npy`` and at least one ``camNN.mp4``."""
    root = Path(root)
    return (root / "poses_bounds.npy").is_file() and bool(list_videos(root))


def read_video(path: Path) -> np.ndarray:
    """Decode every frame of a video to RGB.

    Args:
        path: the video file.

    Returns:
        (T, H, W, 3) uint8 frames, T >= 1; an unreadable, truncated or empty video is refused.
    """
    import imageio_ffmpeg

    ck.require_file(path, "video file")
    try:
        gen = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
        w, h = next(gen)["size"]
        frames = [np.frombuffer(buf, dtype=np.uint8) for buf in gen]
    except Exception as e:  # noqa: BLE001 - ffmpeg failures arrive as OSError, RuntimeError, StopIteration, ...
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise SceneFormatError(path, f"cannot be decoded as a video ({type(e).__name__}: {first})") from e
    if not frames:
        raise SceneFormatError(path, "video holds no frames")
    for f, buf in enumerate(frames):
        if buf.size != w * h * 3:
            raise SceneFormatError(path, f"frame {f} is truncated ({buf.size} bytes, expected {w * h * 3} for "
                                         f"{w}x{h} RGB)")
    return np.stack(frames).reshape(len(frames), h, w, 3)


def read_videos(videos: list[Path], k: int) -> np.ndarray:
    """Decode the cameras' videos and area-downsample them by k.

    Returns:
        (n_cams, T, H // k, W // k, 3) float32 in [0, 1] and the decoded (H, W); videos of another
        frame count or size than the first are refused.
    """
    out, first = [], None
    for path in videos:
        frames = read_video(path)
        if first is None:
            first = (path, frames.shape)
        elif frames.shape[1:3] != first[1][1:3]:
            raise SceneFormatError(path, f"frame size {frames.shape[2]}x{frames.shape[1]} (WxH) differs from "
                                         f"{first[1][2]}x{first[1][1]} of {first[0].name}")
        elif frames.shape[0] != first[1][0]:
            raise SceneFormatError(path, f"holds {frames.shape[0]} frames but {first[0].name} holds {first[1][0]}")
        out.append(np.stack([ck.area_downsample(f.astype(np.float32) / 255.0, k) for f in frames]))
    return np.stack(out), tuple(first[1][1:3])


def rig_split(n_cams: int, n_frames: int, train_ids, test_ids, path: Path):
    """DyNeRF's split: test = cam00's frames, train = the others' (explicit ids replace either; given only
    one, the other is its complement).

    Returns:
        train (M,) and test (T,) int64 view ids.
    """
    n = n_cams * n_frames
    ids = np.arange(n)
    train = ck.explicit_ids(train_ids, n, path, "train")
    test = ck.explicit_ids(test_ids, n, path, "test")
    if test is None:
        test = np.arange(n_frames) if train is None else np.setdiff1d(ids, train)
    if train is None:
        train = np.setdiff1d(ids, test)
    ck.check_nonempty(train, path, "train")
    ck.check_nonempty(test, path, "test")
    return train, test


def load_dynerf(root, *, views=None, downsample=None, ndc=None, train_ids=None, test_ids=None) -> Scene:
    """Load a DyNeRF multi-view video scene.

    Args:
        root: folder with poses_bounds.npy and cam00.mp4, cam01.mp4, ...
        views: keep this many training views (frames of the training cameras), spread uniformly
            over them (the first ``views`` of an explicit ``train_ids`` list).
        downsample: integer factor; frames are area-averaged and K scaled.
        ndc: warp rays to NDC (default True, forward-facing).
        train_ids, test_ids: explicit view ids (camera-major) replacing cam00-is-test.

    Returns:
        a :class:`Scene` with ``times`` (val_ids = test_ids).
    """
    root = Path(root)
    k = ck.check_downsample(downsample, root)
    ndc = True if ndc is None else bool(ndc)
    pb_path = root / "poses_bounds.npy"
    c2w_gl, hwf, bounds = read_poses_bounds(pb_path)
    n_cams = c2w_gl.shape[0]
    videos = list_videos(ck.require_dir(root, "scene folder"))
    if len(videos) != n_cams:
        names = ", ".join(v.name for v in videos) or "none"
        raise SceneFormatError(pb_path, f"has {n_cams} camera rows but the folder holds {len(videos)} videos "
                                        f"camNN.mp4 ({names})")
    frames, native = read_videos(videos, k)
    n_frames, size = frames.shape[1], frames.shape[2:4]
    train, test = rig_split(n_cams, n_frames, train_ids, test_ids, pb_path)
    train = ck.select_views(train, views, pb_path, ordered=train_ids is not None)

    K_cam = llff_intrinsics(hwf, native, k, pb_path)
    c2w_cam, bounds, scale, recenter = normalise_poses(c2w_gl, bounds)
    cam_ids, frame_ids = np.repeat(np.arange(n_cams), n_frames), np.tile(np.arange(n_frames), n_cams)
    K, c2w = K_cam[cam_ids], c2w_cam[cam_ids]
    near, far = 0.9 * float(bounds.min()), float(bounds.max())
    if not ndc:
        far *= corner_stretch(K_cam, size)
    bbox = NDC_BBOX.copy() if ndc else frustum_box(K_cam, c2w_cam, size, near, far)
    times = (frame_ids / max(n_frames - 1, 1)).astype(np.float32)
    meta = {"scale": scale, "recenter": recenter, "bounds": bounds, "ndc_near": NDC_NEAR,
            "files": [v.name for v in videos], "downsample": k, "cameras": n_cams, "frames": n_frames,
            "camera_ids": cam_ids, "frame_ids": frame_ids}
    mesh = ck.read_gt_mesh(root, recenter @ np.diag([scale, scale, scale, 1.0]))
    if mesh is not None:
        meta["mesh"] = mesh
    return Scene(
        images=frames.reshape((-1,) + frames.shape[2:]), intrinsics=K, c2w=c2w, near=near, far=far,
        train_ids=train, val_ids=test.copy(), test_ids=test, bbox=bbox, ndc=ndc, name=root.resolve().name,
        fmt="dynerf", path=root, meta=meta, times=times,
    )
