"""Write a Scene in the published on-disk layouts: Blender (NeRF synthetic), LLFF, DTU (IDR / NeuS), RE10K,
D-NeRF and DyNeRF.

* ``blender``: ``transforms_{train,val,test}.json`` ({"camera_angle_x", "frames": [{"file_path":
  "./train/r_0", "rotation": 0.0, "transform_matrix": OpenGL-axes c2w}]}), RGBA 8-bit PNGs with
  un-premultiplied colour and coverage alpha, plus ``<file_path>_depth.exr`` (float32 ray distance,
  channel "Y") and ``<file_path>_normal.exr`` (world normals, RGB) when the scene has them.
* ``llff``: ``poses_bounds.npy`` (N, 17) float64 rows [flattened 3x5 (down, right, back, centre, hwf),
  near, far] with per-view z-depth bounds, ``images/imageNNN.png`` and ``images_4/`` (4x area-averaged).
* ``dtu``: ``cameras.npz`` (``world_mat_i`` = [K [R|t]; 0 0 0 1], ``scale_mat_i`` = unit sphere ->
  world), ``image/NNNNNN.png`` (RGB composited on black) and ``mask/NNN.png`` (0 / 255).
* ``re10k``: every view in index order as one RealEstate-10K sequence: ``<name>-<seed>.txt`` (first
  line ``synthetic://frugal_jax/<name>/<seed>``, then per view ``timestamp fx/W fy/H cx/W cy/H 0 0``
  and the row-major 3x4 world-to-camera matrix, OpenCV axes), timestamps ``33366 i`` microseconds,
  and ``frames/<timestamp>.png`` (RGB as the scene shows it). The scene's splits and bounds are not
  stored: the loader applies the 0/10/20/30 protocol (write 31+ views for the full protocol).

* ``dnerf`` (D-NeRF, dynamic scenes with ``scene.times``): the Blender layout with a ``"time"`` per
  frame ({"file_path", "rotation", "time", "transform_matrix"}). Each view's PNG (and depth EXR) is
  written once, into the first of train, test, val that lists it; a view listed again (the synthetic
  scenes' val = test) is a frame pointing at that file, which the loader reads as the same view.
* ``dynerf`` (DyNeRF / Neural 3D Video, dynamic scenes from a fixed rig): ``poses_bounds.npy``
  (n_cams, 17) in LLFF's layout (bounds over all of a camera's frames) and ``camNN.mp4`` per camera,
  losslessly coded (H.264 RGB, libx264rgb ``-qp 0``: 8-bit frames decode exactly). The views must be
  n_cams fixed cameras x T frames at times f / (T - 1) (:func:`rig_layout`); cam00 is the loader's test camera.

Every format also gets ``gt_mesh.ply`` (float32 vertices, in the scene's world frame, which is the
file's frame in all four formats) when ``scene.meta["mesh"]`` is set; the loaders read it back into
their own frames. PNGs and EXRs go through :mod:`frugal_jax.io`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ... import cameras
from ...io import to_uint8, write_exr, write_png
from ..gt_mesh import write_gt_mesh
from ..transient import write_transient_scene

WRITER_FORMATS = ("blender", "llff", "dtu", "re10k", "dnerf", "dynerf", "transient")
DNERF_FILE_ORDER = ("train", "test", "val")  # the split a view's file is written under: the first listing it
#: ffmpeg settings of the DyNeRF videos: H.264 in RGB with quantiser 0, i.e. lossless 8-bit frames.
VIDEO_CODEC, VIDEO_PIXEL_FORMAT, VIDEO_PARAMS = "libx264rgb", "rgb24", ["-qp", "0", "-preset", "medium"]
VIDEO_FPS = 30
LLFF_FACTOR = 4
RE10K_FRAME_STEP_US = 33366  # one frame at 29.97 fps, in microseconds


def _write_png(path: Path, img) -> None:
    """:func:`frugal_jax.io.write_png`, creating the folder first."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_png(path, img)


def _write_exr(path: Path, arr) -> None:
    """:func:`frugal_jax.io.write_exr` ((H, W) -> channel "Y", (H, W, 3) -> "R", "G", "B"), creating the folder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_exr(path, arr)


def scene_alpha(scene) -> np.ndarray:
    """(N, H, W) coverage: the masks of a scene composited on a background, ones for opaque scenes."""
    if scene.background is None or scene.masks is None:
        return np.ones(scene.images.shape[:3])
    return np.asarray(scene.masks, dtype=np.float64)


def object_colors(scene) -> np.ndarray:
    """(N, H, W, 3) un-premultiplied colour: (image - (1 - alpha) background) / alpha (0 where alpha = 0)."""
    img = np.asarray(scene.images, dtype=np.float64)
    if scene.background is None or scene.masks is None:
        return img
    a = scene_alpha(scene)[..., None]
    fg = img - (1.0 - a) * np.asarray(scene.background, dtype=np.float64)
    return np.clip(np.where(a > 0, fg / np.where(a > 0, a, 1.0), 0.0), 0.0, 1.0)


def on_black(scene) -> np.ndarray:
    """(N, H, W, 3) images composited on black instead of the scene's background."""
    img = np.asarray(scene.images, dtype=np.float64)
    if scene.background is None or scene.masks is None:
        return img
    a = scene_alpha(scene)[..., None]
    return np.clip(img - (1.0 - a) * np.asarray(scene.background, dtype=np.float64), 0.0, 1.0)


def _centred_square_pixels(scene, fmt: str):
    """Check fx == fy and a centred principal point in every view; return the (N,) focal lengths."""
    K = np.asarray(scene.intrinsics, dtype=np.float64)
    fx, fy, cx, cy = K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]
    if not np.allclose(fx, fy, rtol=1e-6, atol=0.0):
        raise ValueError(f"{fmt} format needs fx == fy (square pixels); got fx {fx[0]}, fy {fy[0]}")
    if not (np.allclose(cx, 0.5 * scene.width, atol=1e-6) and np.allclose(cy, 0.5 * scene.height, atol=1e-6)):
        raise ValueError(f"{fmt} format needs the principal point at the image centre "
                         f"({0.5 * scene.width}, {0.5 * scene.height}); got ({cx[0]}, {cy[0]})")
    return fx


def _split_ids(scene):
    return (("train", scene.train_ids), ("val", scene.val_ids), ("test", scene.test_ids))


def write_blender(scene, out_dir: Path) -> Path:
    """Blender / NeRF-synthetic layout (see module docs). One shared focal length is required."""
    fx = _centred_square_pixels(scene, "blender")
    if not np.allclose(fx, fx[0], rtol=1e-9):
        raise ValueError("blender format has one camera_angle_x per file; the views' focal lengths differ")
    angle_x = float(2.0 * np.arctan(0.5 * scene.width / fx[0]))
    rgba = np.concatenate([object_colors(scene), scene_alpha(scene)[..., None]], axis=-1)
    normals = scene.meta.get("normals") if isinstance(scene.meta, dict) else None
    out_dir.mkdir(parents=True, exist_ok=True)
    for split, ids in _split_ids(scene):
        frames = []
        for j, i in enumerate(np.asarray(ids, dtype=np.int64)):
            rel = f"./{split}/r_{j}"
            gl = cameras.opengl_to_opencv(np.asarray(scene.c2w[i], dtype=np.float64))
            frames.append({"file_path": rel, "rotation": 0.0, "transform_matrix": gl.tolist()})
            base = out_dir / split / f"r_{j}"
            _write_png(base.with_name(base.name + ".png"), rgba[i])
            if scene.depth is not None:
                _write_exr(base.with_name(base.name + "_depth.exr"), scene.depth[i])
            if normals is not None:
                _write_exr(base.with_name(base.name + "_normal.exr"), normals[i])
        doc = {"camera_angle_x": angle_x, "frames": frames}
        (out_dir / f"transforms_{split}.json").write_text(json.dumps(doc, indent=2))
    write_gt_mesh(scene, out_dir)
    return out_dir


def view_z_bounds(scene) -> np.ndarray:
    """(N, 2) min / max camera z-depth of the content each view sees (scene near / far without depth)."""
    n = scene.n_views
    depth_z = scene.meta.get("depth_z") if isinstance(scene.meta, dict) else None
    if depth_z is None and scene.depth is not None:
        z = []
        for i in range(n):
            _, d = scene.rays(i)
            z.append(np.asarray(scene.depth[i], dtype=np.float64) * (d @ scene.c2w[i][:3, 2]))
        depth_z = np.stack(z)
    bounds = np.tile([float(scene.near), float(scene.far)], (n, 1))
    if depth_z is None:
        return bounds
    for i in range(n):
        z = np.asarray(depth_z[i], dtype=np.float64)
        z = z[z > 0]
        if z.size:
            bounds[i] = z.min(), z.max()
    return bounds


def llff_poses_bounds(scene) -> np.ndarray:
    """(N, 17) float64 LLFF rows: 3x5 [down, right, back, centre, (H, W, focal)] flattened, near, far."""
    focal = _centred_square_pixels(scene, "llff")
    c2w = np.asarray(scene.c2w, dtype=np.float64)
    right, down, forward = c2w[:, :3, 0], c2w[:, :3, 1], c2w[:, :3, 2]
    hwf = np.stack([np.full(len(c2w), float(scene.height)), np.full(len(c2w), float(scene.width)), focal], -1)
    mat = np.stack([down, right, -forward, c2w[:, :3, 3], hwf], axis=-1)  # (N, 3, 5), columns
    return np.concatenate([mat.reshape(-1, 15), view_z_bounds(scene)], axis=-1)


def downsample_area(img, factor: int) -> np.ndarray:
    """(H, W, C) -> (H / factor, W / factor, C) by averaging factor x factor blocks."""
    h, w, c = img.shape
    return img.reshape(h // factor, factor, w // factor, factor, c).mean(axis=(1, 3))


def write_llff(scene, out_dir: Path) -> Path:
    """LLFF layout (see module docs); H and W must be divisible by 4 for images_4."""
    if scene.height % LLFF_FACTOR or scene.width % LLFF_FACTOR:
        raise ValueError(f"llff writer needs height and width divisible by {LLFF_FACTOR} for images_{LLFF_FACTOR}; "
                         f"got {scene.height}x{scene.width} (HxW)")
    rows = llff_poses_bounds(scene)
    out_dir.mkdir(parents=True, exist_ok=True)
    np.save(out_dir / "poses_bounds.npy", rows)
    digits = max(3, len(str(scene.n_views - 1)))
    for i in range(scene.n_views):
        img = np.asarray(scene.images[i], dtype=np.float64)
        name = f"image{i:0{digits}d}.png"
        _write_png(out_dir / "images" / name, img)
        _write_png(out_dir / f"images_{LLFF_FACTOR}" / name, downsample_area(img, LLFF_FACTOR))
    write_gt_mesh(scene, out_dir)
    return out_dir


def enclosing_sphere(scene):
    """(centre (3,), radius) enclosing the object: GT mesh vertices if meta has "mesh", else the bbox; radius +5%."""
    mesh = scene.meta.get("mesh") if isinstance(scene.meta, dict) else None
    if mesh is not None:
        pts = np.asarray(mesh.vertices, dtype=np.float64)
    else:
        b = np.asarray(scene.bbox, dtype=np.float64)
        pts = np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    center = 0.5 * (pts.min(0) + pts.max(0))
    return center, 1.05 * float(np.max(np.linalg.norm(pts - center, axis=-1)))


def dtu_cameras(scene) -> dict:
    """{"world_mat_i", "scale_mat_i"} (4, 4) float64 arrays of every view, IDR / NeuS convention."""
    center, radius = enclosing_sphere(scene)
    scale = np.diag([radius, radius, radius, 1.0])
    scale[:3, 3] = center
    out = {}
    for i in range(scene.n_views):
        w2c = cameras.world_to_camera(np.asarray(scene.c2w[i], dtype=np.float64))
        P = np.eye(4)
        P[:3, :4] = np.asarray(scene.intrinsics[i], dtype=np.float64) @ w2c[:3, :4]
        out[f"world_mat_{i}"] = P
        out[f"scale_mat_{i}"] = scale.copy()
    return out


def write_dtu(scene, out_dir: Path) -> Path:
    """DTU (IDR / NeuS) layout (see module docs); masks are alpha >= 0.5."""
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez(out_dir / "cameras.npz", **dtu_cameras(scene))
    rgb = on_black(scene)
    masks = np.ones(scene.images.shape[:3]) if scene.masks is None else np.asarray(scene.masks) >= 0.5
    for i in range(scene.n_views):
        _write_png(out_dir / "image" / f"{i:06d}.png", rgb[i])
        _write_png(out_dir / "mask" / f"{i:03d}.png", masks[i].astype(np.float64))
    write_gt_mesh(scene, out_dir)
    return out_dir


def re10k_lines(scene, step_us: int = RE10K_FRAME_STEP_US) -> tuple[list[str], np.ndarray]:
    """The camera-file lines of an RE10K sequence (URL first) and the (N,) int64 timestamps.

    Numbers are written with 17 significant digits, so they read back exactly.
    """
    seed = scene.meta.get("seed", 0) if isinstance(scene.meta, dict) else 0
    lines = [f"synthetic://frugal_jax/{scene.name or 'scene'}/{seed}"]
    timestamps = step_us * np.arange(scene.n_views, dtype=np.int64)
    K = np.asarray(scene.intrinsics, dtype=np.float64)
    w, h = float(scene.width), float(scene.height)
    for i, ts in enumerate(timestamps):
        w2c = cameras.world_to_camera(np.asarray(scene.c2w[i], dtype=np.float64))
        intr = [K[i, 0, 0] / w, K[i, 1, 1] / h, K[i, 0, 2] / w, K[i, 1, 2] / h]
        numbers = " ".join(f"{x:.17g}" for x in intr + [0.0, 0.0] + w2c[:3, :4].reshape(-1).tolist())
        lines.append(f"{int(ts)} {numbers}")
    return lines, timestamps


def write_re10k(scene, out_dir: Path) -> Path:
    """RealEstate-10K layout (see module docs): one camera file and frames/<timestamp>.png."""
    seed = scene.meta.get("seed", 0) if isinstance(scene.meta, dict) else 0
    lines, timestamps = re10k_lines(scene)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{scene.name or 'scene'}-{seed}.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    for i, ts in enumerate(timestamps):
        _write_png(out_dir / "frames" / f"{int(ts)}.png", np.asarray(scene.images[i], dtype=np.float64))
    write_gt_mesh(scene, out_dir)
    return out_dir


def _require_times(scene, fmt: str) -> np.ndarray:
    """``scene.times`` as (N,) float32, refusing a static scene or times outside [0, 1]."""
    if scene.times is None:
        raise ValueError(f"{fmt} format stores dynamic scenes; this scene has no times (scene.times is None)")
    times = np.asarray(scene.times, dtype=np.float32).reshape(-1)
    if times.shape[0] != scene.n_views or not np.all((times >= 0.0) & (times <= 1.0)):
        raise ValueError(f"{fmt} format needs one time in [0, 1] per view; got {times.shape[0]} times for "
                         f"{scene.n_views} views, range [{times.min()}, {times.max()}]")
    return times


def dnerf_files(scene) -> tuple[dict, dict]:
    """Where :func:`write_dnerf` puts each view: ({view: "./<split>/r_<j>"}, {split: [(view, file_path)]}).

    A view's file lies in the first split of DNERF_FILE_ORDER that lists it (j: its position there).
    """
    splits = dict(_split_ids(scene))
    first = {}
    for split in DNERF_FILE_ORDER:
        for j, i in enumerate(np.asarray(splits[split], dtype=np.int64)):
            first.setdefault(int(i), f"./{split}/r_{j}")
    listed = {split: [(int(i), first[int(i)]) for i in np.asarray(ids, dtype=np.int64)]
              for split, ids in _split_ids(scene)}
    return first, listed


def write_dnerf(scene, out_dir: Path) -> Path:
    """D-NeRF layout (see module docs): Blender's files plus a per-frame "time"; one shared focal length."""
    times = _require_times(scene, "dnerf")
    fx = _centred_square_pixels(scene, "dnerf")
    if not np.allclose(fx, fx[0], rtol=1e-9):
        raise ValueError("dnerf format has one camera_angle_x per file; the views' focal lengths differ")
    angle_x = float(2.0 * np.arctan(0.5 * scene.width / fx[0]))
    rgba = np.concatenate([object_colors(scene), scene_alpha(scene)[..., None]], axis=-1)
    out_dir.mkdir(parents=True, exist_ok=True)
    first, listed = dnerf_files(scene)
    for i, rel in first.items():
        base = out_dir / rel
        _write_png(base.with_name(base.name + ".png"), rgba[i])
        if scene.depth is not None:
            _write_exr(base.with_name(base.name + "_depth.exr"), scene.depth[i])
    for split, entries in listed.items():
        frames = [{"file_path": rel, "rotation": 0.0, "time": float(times[i]),
                   "transform_matrix": cameras.opengl_to_opencv(np.asarray(scene.c2w[i], np.float64)).tolist()}
                  for i, rel in entries]
        doc = {"camera_angle_x": angle_x, "frames": frames}
        (out_dir / f"transforms_{split}.json").write_text(json.dumps(doc, indent=2))
    write_gt_mesh(scene, out_dir)
    return out_dir


def rig_layout(scene) -> np.ndarray:
    """(n_cams, T) view indices of a multi-view video scene: row c holds camera c's views in time order.

    Cameras are the distinct (K, c2w) pairs in order of first appearance; every camera must have
    T views at times f / (T - 1), f = 0 .. T - 1 (ValueError otherwise).
    """
    times = _require_times(scene, "dynerf").astype(np.float64)
    K, c2w = np.asarray(scene.intrinsics, np.float64), np.asarray(scene.c2w, np.float64)
    owner = np.full(scene.n_views, -1)
    firsts = []
    for i in range(scene.n_views):
        for c, j in enumerate(firsts):
            if np.allclose(c2w[i], c2w[j], rtol=0.0, atol=1e-9) and np.allclose(K[i], K[j], rtol=1e-9, atol=0.0):
                owner[i] = c
                break
        else:
            owner[i] = len(firsts)
            firsts.append(i)
    rows = [np.nonzero(owner == c)[0] for c in range(len(firsts))]
    rows = [r[np.argsort(times[r], kind="stable")] for r in rows]
    n_frames = len(rows[0])
    want = np.arange(n_frames) / max(n_frames - 1, 1)
    for c, r in enumerate(rows):
        if len(r) != n_frames:
            raise ValueError(f"dynerf format needs every camera to have the same frames; camera {c} has {len(r)} "
                             f"views, camera 0 has {n_frames}")
        if not np.allclose(times[r], want, rtol=0.0, atol=1e-6):
            raise ValueError(f"dynerf format needs frame f of every camera at time f / (T - 1); camera {c} has times "
                             f"{times[r].tolist()}")
    return np.stack(rows)


def write_video_lossless(path: Path, frames) -> None:
    """Write (T, H, W, 3) frames in [0, 1] as a lossless H.264 RGB mp4 (see VIDEO_CODEC, VIDEO_PARAMS)."""
    import imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, format="FFMPEG", mode="I", fps=VIDEO_FPS, codec=VIDEO_CODEC,
                            pixelformat=VIDEO_PIXEL_FORMAT, macro_block_size=1, output_params=list(VIDEO_PARAMS),
                            ffmpeg_log_level="error") as writer:
        for frame in frames:
            writer.append_data(to_uint8(frame))


def dynerf_video_name(c: int, n_cams: int) -> str:
    """File name of camera c's video: cam00.mp4, cam01.mp4, ... (more digits past 100 cameras)."""
    return f"cam{c:0{max(2, len(str(n_cams - 1)))}d}.mp4"


def write_dynerf(scene, out_dir: Path) -> Path:
    """DyNeRF layout (see module docs): poses_bounds.npy (one row per camera) and one video per camera."""
    rows = rig_layout(scene)
    pb = llff_poses_bounds(scene)
    bounds = pb[:, 15:17]
    cam_pb = pb[rows[:, 0]].copy()
    cam_pb[:, 15], cam_pb[:, 16] = bounds[rows, 0].min(axis=1), bounds[rows, 1].max(axis=1)
    out_dir.mkdir(parents=True, exist_ok=True)
    np.save(out_dir / "poses_bounds.npy", cam_pb)
    images = np.asarray(scene.images, dtype=np.float64)
    for c, views in enumerate(rows):
        write_video_lossless(out_dir / dynerf_video_name(c, len(rows)), images[views])
    write_gt_mesh(scene, out_dir)
    return out_dir


def image_files(scene, fmt: str, out_dir) -> list[tuple[int, Path]]:
    """The image files :func:`write_scene` writes for ``scene`` in format ``fmt``, with their view indices.

    Returns:
        (view index into ``scene``, file) pairs in the order the format's loader reads them
        (Blender: train, val, test files; a view in two splits appears twice; D-NeRF: each view's
        one file, in view order). LLFF lists ``images/`` and then ``images_4/`` (its 4x
        area-averaged copies). DyNeRF stores videos, not image files (ValueError).
    """
    out_dir = Path(out_dir)
    if fmt == "dnerf":
        first, _ = dnerf_files(scene)
        return [(i, out_dir / f"{first[i][2:]}.png") for i in sorted(first)]
    if fmt == "dynerf":
        raise ValueError("dynerf scenes store one video per camera, not image files")
    if fmt == "blender":
        return [(int(i), out_dir / split / f"r_{j}.png") for split, ids in _split_ids(scene)
                for j, i in enumerate(np.asarray(ids, dtype=np.int64))]
    if fmt == "llff":
        digits = max(3, len(str(scene.n_views - 1)))
        return [(i, out_dir / folder / f"image{i:0{digits}d}.png")
                for folder in ("images", f"images_{LLFF_FACTOR}") for i in range(scene.n_views)]
    if fmt == "dtu":
        return [(i, out_dir / "image" / f"{i:06d}.png") for i in range(scene.n_views)]
    if fmt == "re10k":
        _, timestamps = re10k_lines(scene)
        return [(i, out_dir / "frames" / f"{int(ts)}.png") for i, ts in enumerate(timestamps)]
    raise ValueError(f"unknown scene format {fmt!r}; expected one of {WRITER_FORMATS}")


def write_scene(scene, fmt: str, out_dir) -> Path:
    """Write ``scene`` to ``out_dir`` (created) in format ``fmt`` (one of WRITER_FORMATS).

    Returns:
        The output folder as a Path.
    """
    writers = {"blender": write_blender, "llff": write_llff, "dtu": write_dtu, "re10k": write_re10k,
               "dnerf": write_dnerf, "dynerf": write_dynerf, "transient": write_transient_scene}
    if fmt not in writers:
        raise ValueError(f"unknown scene format {fmt!r}; expected one of {WRITER_FORMATS}")
    return writers[fmt](scene, Path(out_dir))
