"""The "dynamic" procedural scene: a static set plus moving objects, exact at every time t in [0, 1].

Content (Blender-like, as the "object" scene: box [-1.5, 1.5]^3, white background, alpha):

* static: a textured slab (top face at z = -0.65) and, standing on it, a textured sphere and a
  textured box; they never move;
* moving (labels :data:`MOVING_LABELS`), each an exact analytic function of t:

  - ``"flying_sphere"`` translates on a half circle above the set, bobbing up and down:
    centre ``(R cos(a + pi t), R sin(a + pi t), h + b sin(2 pi t))``;
  - ``"spinning_box"`` (textured, upright on the slab) turns about the vertical through its
    centre by ``2 pi turns t``;
  - ``"pulsing_sphere"`` resting on the slab changes size, ``r(t) = r0 (1 + amp sin(2 pi t))``,
    and colour, its texture colours blending ``(1 - s) A + s B`` with ``s = (1 - cos(2 pi t)) / 2``.

  No two objects overlap at any t (the four standing ones take one quadrant of the slab each, the
  flying sphere stays above them all).

Cameras, as D-NeRF's synthetic scenes: a monocular camera that "teleports": training frame i has
time i / (views - 1) and its own random (seeded) pose on the upper hemisphere of radius 4 looking at
the origin; test frames have evenly spread times and their own random poses
(:func:`dynamic_cameras`). :func:`make_dynamic_rig` renders the same scene from a fixed rig of
forward-facing cameras on an arc over T frames instead (DyNeRF-like multi-view video).

Every frame is rendered at its own time with :func:`.render.render_view`; the static content alone
(moving objects removed) is rendered with the same cameras, and ``moving_mask`` marks the pixels
whose first hit, for any sub-pixel ray, is a moving object.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from ... import cameras
from ..scene import Scene
from .primitives import Box, Sphere, rotation_matrix
from .render import render_view, subpixel_offsets, trace
from .scenes import OBJECT_CAMERA_ANGLE_X, OBJECT_RADIUS, Light, Material, SceneSpec, _colors, _texture
from .textures import Texture

DYNAMIC_TEST_VIEWS = 20
DYNAMIC_NEAR, DYNAMIC_FAR = 2.0, 6.0
DYNAMIC_BBOX = np.array([[-1.5, -1.5, -1.5], [1.5, 1.5, 1.5]])
SLAB_TOP = -0.65
SLAB_HALF = (1.0, 1.0, 0.1)
REST_GAP = 0.02  # standing objects hover this far above the slab (no coincident surfaces)
QUADRANT = 0.55  # |x|, |y| of the standing objects' centres
MOVING_LABELS = ("flying_sphere", "spinning_box", "pulsing_sphere")
CAMERA_ELEVATION = (0.15, 1.2)  # radians above the xy-plane, upper hemisphere (sin-uniform)
RIG_ARC = np.deg2rad(60.0)  # azimuth span of the rig's cameras
RIG_ELEVATION = 0.45
RIG_CAMERAS, RIG_FRAMES = 6, 30


@dataclasses.dataclass(frozen=True, eq=False)
class DynamicLayout:
    """The time-independent parameters of the dynamic scene, drawn from a seed (see the module docs).

    Attributes:
        static: tuple of (label, shape, material) of the static content.
        fly_radius, fly_phase, fly_height, fly_bob: the flying sphere's path. fly_size: its radius.
        spin_center: (3,). spin_half: (3,). spin_angle: initial turn (radians). spin_turns: turns over t in [0, 1].
        pulse_center: (2,) its (x, y). pulse_r0, pulse_amp: radius r0 (1 + amp sin(2 pi t)).
        pulse_colors: (2, 2, 3) texture colours at s = 0 and s = 1. pulse_freq: stripes repetitions.
        materials: {label: Material} of the flying sphere and the spinning box.
        lights: tuple of :class:`Light`. ambient: float. seed: int.
    """

    static: tuple
    fly_radius: float
    fly_phase: float
    fly_height: float
    fly_bob: float
    fly_size: float
    spin_center: np.ndarray
    spin_half: np.ndarray
    spin_angle: float
    spin_turns: float
    pulse_center: np.ndarray
    pulse_r0: float
    pulse_amp: float
    pulse_colors: np.ndarray
    pulse_freq: tuple
    materials: dict
    lights: tuple
    ambient: float
    seed: int


def _material(kind: str, shape: str, rng) -> Material:
    """A random :class:`Material` with a ``kind`` texture sized for ``shape`` (as the object scene's)."""
    return Material(_texture(kind, shape, rng), specular=rng.uniform(0.1, 0.3),
                    shininess=float(rng.choice([16.0, 32.0, 64.0])))


def _upright(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` about world +z."""
    return rotation_matrix(np.array([0.0, 0.0, 1.0]), angle)


@functools.lru_cache(maxsize=16)
def dynamic_layout(seed: int = 0) -> DynamicLayout:
    """The dynamic scene's layout for ``seed`` (cached: the same seed gives the same object)."""
    rng = np.random.default_rng([seed, 4])
    quads = rng.permutation([[-1, 1], [1, 1], [1, -1], [-1, -1]]) * QUADRANT
    quads = quads + rng.uniform(-0.05, 0.05, (4, 2))
    kinds = list(rng.permutation(["checker", "stripes", "noise", "image"]))
    slab = Box(center=[0.0, 0.0, SLAB_TOP - SLAB_HALF[2]], half=SLAB_HALF)
    slab_mat = Material(Texture("checker", _colors(rng), _int_pair(rng, 5, 6)), specular=0.05, shininess=16.0)
    r_sphere = rng.uniform(0.22, 0.3)
    sphere = Sphere(center=[quads[0, 0], quads[0, 1], SLAB_TOP + REST_GAP + r_sphere], radius=r_sphere)
    half = rng.uniform(0.14, 0.22, 3)
    box = Box(center=[quads[1, 0], quads[1, 1], SLAB_TOP + REST_GAP + half[2]], half=half,
              rotation=_upright(rng.uniform(0.0, np.pi)))
    static = (("slab", slab, slab_mat), ("sphere", sphere, _material(kinds[0], "sphere", rng)),
              ("box", box, _material(kinds[1], "box", rng)))
    spin_half = np.array([rng.uniform(0.2, 0.26), rng.uniform(0.1, 0.15), rng.uniform(0.16, 0.24)])
    materials = {"spinning_box": _material(kinds[2], "box", rng), "flying_sphere": _material(kinds[3], "sphere", rng)}
    pulse_colors = np.stack([_colors(rng), _colors(rng)[::-1]])
    return DynamicLayout(
        static=static, fly_radius=rng.uniform(0.6, 0.75), fly_phase=rng.uniform(0.0, 2.0 * np.pi),
        fly_height=rng.uniform(0.38, 0.45), fly_bob=rng.uniform(0.08, 0.12), fly_size=rng.uniform(0.16, 0.2),
        spin_center=np.array([quads[2, 0], quads[2, 1], SLAB_TOP + REST_GAP + spin_half[2]]), spin_half=spin_half,
        spin_angle=rng.uniform(0.0, np.pi), spin_turns=float(rng.choice([0.5, 0.75, 1.0])),
        pulse_center=quads[3].copy(), pulse_r0=rng.uniform(0.17, 0.21), pulse_amp=rng.uniform(0.3, 0.4),
        pulse_colors=pulse_colors, pulse_freq=(_int_pair(rng, 3, 5)[0], 2), materials=materials,
        lights=(Light([0.5, 0.3, 0.8], 0.75), Light([-0.6, -0.5, 0.25], 0.3)), ambient=0.25, seed=int(seed))


def _int_pair(rng, lo: int, hi: int) -> tuple:
    """(n, n), n a random integer in [lo, hi]."""
    n = int(rng.integers(lo, hi + 1))
    return (n, n)


def _check_time(t) -> float:
    t = float(t)
    if not 0.0 <= t <= 1.0:
        raise ValueError(f"time must lie in [0, 1], got {t!r}")
    return t


def flying_center(layout: DynamicLayout, t: float) -> np.ndarray:
    """(3,) centre of the flying sphere at time t: a half circle of radius R, bobbing by b sin(2 pi t)."""
    a = layout.fly_phase + np.pi * t
    return np.array([layout.fly_radius * np.cos(a), layout.fly_radius * np.sin(a),
                     layout.fly_height + layout.fly_bob * np.sin(2.0 * np.pi * t)])


def spin_rotation(layout: DynamicLayout, t: float) -> np.ndarray:
    """(3, 3) world-from-local rotation of the spinning box at time t (about world +z)."""
    return _upright(layout.spin_angle + 2.0 * np.pi * layout.spin_turns * t)


def pulse_radius(layout: DynamicLayout, t: float) -> float:
    """Radius of the pulsing sphere at time t, r0 (1 + amp sin(2 pi t))."""
    return layout.pulse_r0 * (1.0 + layout.pulse_amp * np.sin(2.0 * np.pi * t))


def pulse_colors(layout: DynamicLayout, t: float) -> np.ndarray:
    """(2, 3) texture colours of the pulsing sphere at time t: (1 - s) A + s B, s = (1 - cos(2 pi t)) / 2."""
    s = 0.5 * (1.0 - np.cos(2.0 * np.pi * t))
    return (1.0 - s) * layout.pulse_colors[0] + s * layout.pulse_colors[1]


def moving_parts(layout: DynamicLayout, t: float) -> tuple:
    """(label, shape, material) of each moving object at time t, in :data:`MOVING_LABELS` order."""
    r = pulse_radius(layout, t)
    pulse = Sphere(center=[layout.pulse_center[0], layout.pulse_center[1], SLAB_TOP + REST_GAP + r], radius=r)
    pulse_mat = Material(Texture("stripes", pulse_colors(layout, t), layout.pulse_freq), specular=0.2,
                         shininess=32.0)
    return (("flying_sphere", Sphere(center=flying_center(layout, t), radius=layout.fly_size),
             layout.materials["flying_sphere"]),
            ("spinning_box", Box(center=layout.spin_center, half=layout.spin_half, rotation=spin_rotation(layout, t)),
             layout.materials["spinning_box"]),
            ("pulsing_sphere", pulse, pulse_mat))


def dynamic_spec(seed: int = 0, t: float = 0.0, moving: bool = True) -> SceneSpec:
    """The dynamic scene at time t as a plain :class:`SceneSpec` (labels name every shape).

    Args:
        seed: layout / texture seed. t: time in [0, 1].
        moving: include the moving objects (False: the static content alone, the same at every t).
    """
    t = _check_time(t)
    layout = dynamic_layout(int(seed))
    parts = layout.static + (moving_parts(layout, t) if moving else ())
    return SceneSpec("dynamic", tuple(p[1] for p in parts), tuple(p[2] for p in parts), tuple(p[0] for p in parts),
                     layout.lights, ambient=layout.ambient, background=np.ones(3), seed=int(seed))


def moving_ids(spec: SceneSpec, labels=MOVING_LABELS) -> np.ndarray:
    """Indices into ``spec.shapes`` of the moving objects (those of ``labels``, default all of them)."""
    return np.array([i for i, label in enumerate(spec.labels) if label in labels], dtype=np.int64)


def moving_first_hits(spec: SceneSpec, K, c2w, height: int, width: int, supersample: int = 2,
                      labels=MOVING_LABELS) -> np.ndarray:
    """(H, W) bool: some sub-pixel ray of the pixel (the grid :func:`.render.render_view` uses) first hits
    a moving object of ``spec`` (one of ``labels``, default any)."""
    k = int(supersample)
    uv = cameras.pixel_centers(height, width)[:, :, None, :] - 0.5 + subpixel_offsets(k)
    o, d = cameras.pixel_rays(np.asarray(K, np.float64), np.asarray(c2w, np.float64), uv)
    hits = trace(spec, o, d)
    return np.isin(hits.shape_id, moving_ids(spec, labels)).reshape(height, width, k * k).any(axis=2)


def hemisphere_poses(n: int, rng, radius: float = OBJECT_RADIUS) -> np.ndarray:
    """(n, 4, 4) random cameras on the upper hemisphere band looking at the origin (world up +z).

    Azimuth is uniform in [0, 2 pi), sin(elevation) uniform over :data:`CAMERA_ELEVATION`.
    """
    azim = rng.uniform(0.0, 2.0 * np.pi, n)
    elev = np.arcsin(rng.uniform(*np.sin(CAMERA_ELEVATION), n))
    eyes = radius * np.stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)], -1)
    return np.stack([cameras.look_at(e, np.zeros(3)) for e in eyes] + [np.eye(4)])[:n]


def frame_times(n: int) -> np.ndarray:
    """(n,) float32 evenly spread times i / (n - 1) (a single frame has time 0)."""
    return (np.arange(n) / max(n - 1, 1)).astype(np.float32)


def dynamic_cameras(views: int, test_views: int, width: int, height: int, seed: int = 0):
    """D-NeRF-like teleporting monocular cameras: train then test frames, each with its own pose and time.

    Returns:
        K (N, 3, 3), c2w (N, 4, 4) and times (N,) float32 with N = views + test_views; training
        frame i has time i / (views - 1), test frames evenly spread times, both sets random poses.
    """
    f = cameras.focal_from_fov(width, OBJECT_CAMERA_ANGLE_X)
    K = cameras.intrinsics(f, f, 0.5 * width, 0.5 * height)
    c2w = np.concatenate([hemisphere_poses(views, np.random.default_rng([seed, 5])),
                          hemisphere_poses(test_views, np.random.default_rng([seed, 6]))])
    times = np.concatenate([frame_times(views), frame_times(test_views)])
    return np.broadcast_to(K, (c2w.shape[0], 3, 3)).copy(), c2w, times


def rig_cameras(n_cams: int, width: int, height: int, radius: float = OBJECT_RADIUS):
    """A fixed forward-facing rig: cameras on a horizontal arc of :data:`RIG_ARC`, all looking at the origin.

    cam00 is the middle of the arc (DyNeRF's test camera); the others follow in arc order.

    Returns:
        K (n_cams, 3, 3), c2w (n_cams, 4, 4).
    """
    offsets = np.linspace(-0.5 * RIG_ARC, 0.5 * RIG_ARC, n_cams) if n_cams > 1 else np.zeros(1)
    mid = n_cams // 2
    order = [mid] + [i for i in range(n_cams) if i != mid]
    azim = offsets[order] - 0.5 * np.pi  # the arc faces the world +y direction from -y
    eyes = radius * np.stack([np.cos(RIG_ELEVATION) * np.cos(azim), np.cos(RIG_ELEVATION) * np.sin(azim),
                              np.full(n_cams, np.sin(RIG_ELEVATION))], -1)
    c2w = np.stack([cameras.look_at(e, np.zeros(3)) for e in eyes])
    f = cameras.focal_from_fov(width, OBJECT_CAMERA_ANGLE_X)
    K = cameras.intrinsics(f, f, 0.5 * width, 0.5 * height)
    return np.broadcast_to(K, (n_cams, 3, 3)).copy(), c2w


def render_frames(seed: int, K, c2w, times, height: int, width: int, supersample: int = 2) -> dict:
    """Render every frame at its own time, plus the static content alone and the moving mask.

    Args:
        seed: scene seed. K: (N, 3, 3). c2w: (N, 4, 4). times: (N,) in [0, 1].
        height, width: image size. supersample: sub-pixel grid size k.

    Returns:
        dict of the keys of :func:`.render.render_view` stacked over (N,), plus "static_rgb"
        (N, H, W, 3) and "static_depth" (N, H, W) of the static content alone and "moving_mask"
        (N, H, W) bool.
    """
    static = dynamic_spec(seed, 0.0, moving=False)
    frames = []
    for i, t in enumerate(np.asarray(times)):
        spec = dynamic_spec(seed, float(t))
        out = render_view(spec, K[i], c2w[i], height, width, supersample)
        still = render_view(static, K[i], c2w[i], height, width, supersample)
        out["static_rgb"], out["static_depth"] = still["rgb"], still["depth"]
        out["moving_mask"] = moving_first_hits(spec, K[i], c2w[i], height, width, supersample)
        frames.append(out)
    return {key: np.stack([f[key] for f in frames]) for key in frames[0]}


def _dynamic_scene(out: dict, K, c2w, times, train_ids, test_ids, seed: int, ndc: bool = False) -> Scene:
    """The :class:`Scene` of rendered frames ``out`` (see :func:`make_dynamic_scene` for the meta keys)."""
    meta = {"moving_mask": out["moving_mask"].astype(bool), "static_images": out["static_rgb"].astype(np.float32),
            "static_depth": out["static_depth"].astype(np.float32),
            "spec_at": functools.partial(dynamic_spec, int(seed)), "seed": int(seed),
            "depth_z": out["depth_z"].astype(np.float32), "normals": out["normals"].astype(np.float32),
            "camera_angle_x": OBJECT_CAMERA_ANGLE_X, "moving_labels": MOVING_LABELS}
    return Scene(images=out["rgb"].astype(np.float32), intrinsics=K, c2w=c2w, near=DYNAMIC_NEAR, far=DYNAMIC_FAR,
                 train_ids=np.asarray(train_ids, np.int64), val_ids=np.asarray(test_ids, np.int64).copy(),
                 test_ids=np.asarray(test_ids, np.int64), bbox=DYNAMIC_BBOX.copy(),
                 masks=out["alpha"].astype(np.float32), depth=out["depth"].astype(np.float32),
                 background=np.ones(3, np.float32), ndc=ndc, name="dynamic", fmt="synthetic", meta=meta,
                 times=np.asarray(times, np.float32))


def make_dynamic_scene(*, width: int = 100, height: int = 100, views: int = 50, test_views: int | None = None,
                       seed: int = 0, supersample: int = 2) -> Scene:
    """Render the dynamic scene as D-NeRF captures it: a teleporting monocular camera.

    Args:
        width, height: image size. views: training frames (times i / (views - 1)).
        test_views: test frames after the training ones, evenly spread times (default 20).
        seed: layout, texture and camera seed. supersample: k x k sub-pixel rays per pixel.

    Returns:
        a :class:`Scene` (fmt "synthetic"; views train then test; val_ids = test_ids) with ``times``,
        alpha ``masks`` and ray-distance ``depth``; its meta holds "moving_mask" (N, H, W) bool,
        "static_images" (N, H, W, 3) and "static_depth" (N, H, W) (the same cameras, moving objects
        removed; ray distance, 0 where it misses), "spec_at"
        (t -> :class:`SceneSpec`), "seed", "depth_z", "normals", "camera_angle_x" and "moving_labels".
    """
    tv = DYNAMIC_TEST_VIEWS if test_views is None else int(test_views)
    K, c2w, times = dynamic_cameras(views, tv, width, height, seed)
    out = render_frames(seed, K, c2w, times, height, width, supersample)
    return _dynamic_scene(out, K, c2w, times, np.arange(views), np.arange(views, views + tv), seed)


def make_dynamic_rig(*, width: int = 100, height: int = 100, cameras: int = RIG_CAMERAS, frames: int = RIG_FRAMES,
                     seed: int = 0, supersample: int = 2) -> Scene:
    """Render the dynamic scene as a DyNeRF-like multi-view video: ``cameras`` fixed cameras x ``frames`` times.

    Args:
        width, height: image size. cameras: rig cameras (see :func:`rig_cameras`). frames: frames per
            camera, frame f at time f / (frames - 1). seed, supersample: as :func:`make_dynamic_scene`.

    Returns:
        a :class:`Scene` with views camera-major (view c * frames + f is camera c at frame f); test
        views are cam00's frames, training views the others'; ndc False (world frame, object-centred
        box); meta as :func:`make_dynamic_scene`'s plus "cameras", "frames", "camera_ids", "frame_ids".
    """
    for label, v in (("cameras", cameras), ("frames", frames)):
        if int(v) != v or v < 1:
            raise ValueError(f"{label} must be an integer >= 1, got {v!r}")
    cameras, frames = int(cameras), int(frames)
    K_cam, c2w_cam = rig_cameras(cameras, width, height)
    cam_ids, frame_ids = np.repeat(np.arange(cameras), frames), np.tile(np.arange(frames), cameras)
    K, c2w, times = K_cam[cam_ids], c2w_cam[cam_ids], frame_times(frames)[frame_ids]
    out = render_frames(seed, K, c2w, times, height, width, supersample)
    scene = _dynamic_scene(out, K, c2w, times, np.arange(frames, cameras * frames), np.arange(frames), seed)
    scene.meta.update(cameras=cameras, frames=frames, camera_ids=cam_ids, frame_ids=frame_ids)
    return scene
