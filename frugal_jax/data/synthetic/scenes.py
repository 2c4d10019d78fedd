"""Procedural scene specs built from a seed, their cameras, and :func:`make_scene`.

Three built-in scenes:

* ``"object"`` (Blender-like): a textured sphere, box, torus and one small extra
  primitive inside radius 1.2 of the origin, no floor, on a white background;
  cameras on a sphere band of radius 4 looking at the origin (world up +z),
  ``camera_angle_x`` 0.6911 as Blender's lego.
* ``"forward"`` (LLFF-like): a sphere, box and torus between z = 2 and 6 in front
  of a textured wall at z = 7.5 that fills every view; cameras on a jittered
  grid in the z = 0 plane, all looking along world +z with image-down = world +y
  (so world "up" is -y), i.e. OpenCV axes aligned with the world.
* ``"dynamic"`` (D-NeRF-like): a static textured set plus objects that move, spin and pulse as
  exact functions of time, seen by a teleporting monocular camera (see :mod:`.dynamic`).

A spec is plain data (:class:`SceneSpec`: primitives, materials, lights), so
any camera can be rendered later with :func:`.render.render_views`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ... import cameras
from ..scene import Scene
from .mesh import scene_mesh
from .primitives import Box, Rectangle, Sphere, Torus, random_rotation, rotation_matrix
from .render import render_views
from .textures import COLOR_IMAGES, Texture

BUILTIN_SCENES = ("object", "forward", "dynamic", "transient")
#: the built-in scenes this module renders (the others: :mod:`.dynamic`, :mod:`.transient`)
STATIC_SCENES = ("object", "forward")

OBJECT_RADIUS = 4.0
OBJECT_CAMERA_ANGLE_X = 0.6911
OBJECT_CONTENT_RADIUS = 1.2
OBJECT_TEST_PHASE = 0.5 * np.pi * (3.0 - np.sqrt(5.0))  # half the golden angle: test azimuths between train ones
FORWARD_WALL_Z = 7.5
FORWARD_FOCAL_SCALE = 0.9  # focal = 0.9 * width, a ~58 degree horizontal field of view (LLFF-like)
FORWARD_GRID_HALF = (0.5, 0.35)  # half extents of the camera plane, world x and y


@dataclasses.dataclass(frozen=True, eq=False)
class Material:
    """Surface appearance: albedo texture, Blinn-Phong specular weight and exponent."""

    texture: Texture
    specular: float = 0.15
    shininess: float = 32.0


@dataclasses.dataclass(frozen=True, eq=False)
class Light:
    """Directional light: ``direction`` (3,) unit vector towards the light, ``color`` (3,) RGB intensity."""

    direction: np.ndarray
    color: np.ndarray

    def __post_init__(self):
        d = np.asarray(self.direction, dtype=np.float64).reshape(3)
        object.__setattr__(self, "direction", d / np.linalg.norm(d))
        object.__setattr__(self, "color", np.broadcast_to(np.asarray(self.color, dtype=np.float64), (3,)).copy())


@dataclasses.dataclass(frozen=True, eq=False)
class SceneSpec:
    """A renderable scene: parallel ``shapes`` / ``materials`` / ``labels``, lights and background.

    Attributes:
        name: scene name. shapes: tuple of primitives. materials: tuple of :class:`Material`.
        labels: tuple of str, one per shape. lights: tuple of :class:`Light`.
        ambient: ambient intensity. background: (3,) colour behind everything, or None (opaque scene).
        seed: the seed it was built from.
    """

    name: str
    shapes: tuple
    materials: tuple
    labels: tuple
    lights: tuple
    ambient: float
    background: np.ndarray | None
    seed: int = 0

    def __post_init__(self):
        if not len(self.shapes) == len(self.materials) == len(self.labels):
            raise ValueError("SceneSpec needs one material and one label per shape")


def _colors(rng) -> np.ndarray:
    """(2, 3) a dark and a light random colour, at least 0.2 apart in every channel, below white."""
    return np.stack([rng.uniform(0.05, 0.35, 3), rng.uniform(0.55, 0.9, 3)])


def _int(rng, lo: int, hi: int) -> int:
    """Random integer in [lo, hi]."""
    return int(rng.integers(lo, hi + 1))


def _pattern_freq(kind: str, shape: str, rng) -> tuple:
    """Repetitions (u, v) of a checker / stripes pattern sized so squares span several pixels."""
    if kind == "checker":
        if shape == "sphere":
            m = _int(rng, 4, 6)
            return (2 * m, m)
        return (_int(rng, 3, 4),) * 2 if shape == "box" else (_int(rng, 12, 16), 4)
    if shape == "sphere":
        return (_int(rng, 3, 5), _int(rng, 2, 3))
    return (_int(rng, 3, 4), 1) if shape == "box" else (8, 2)


def _texture(kind: str, shape: str, rng) -> Texture:
    """A random texture of ``kind`` whose features span several pixels on a ``shape`` of the default size.

    uv ranges differ per primitive (sphere: longitude x colatitude, box: one face, torus: around the
    axis x around the tube), hence the per-shape repetition counts.
    """
    c = _colors(rng)
    if kind in ("checker", "stripes"):
        return Texture(kind, c, _pattern_freq(kind, shape, rng))
    if kind == "noise":
        freq = {"sphere": (2, 1), "box": (1, 1), "torus": (3, 1)}[shape]
        return Texture("noise", c, freq, seed=int(rng.integers(0, 2**31 - 1)), cells=4)
    freq, texels = {"sphere": ((1, 1), 32), "box": ((1, 1), 16), "torus": ((3, 1), 20)}[shape]
    return Texture("image", c, freq, image=str(rng.choice(COLOR_IMAGES + ("brick", "gravel"))), texels=texels)


def _place(radii, sample_center, rng, gap: float = 0.05, tries: int = 2000):
    """Non-overlapping centres for bounding spheres of ``radii`` by rejection sampling.

    Args:
        radii: bounding radii. sample_center: f(rng, radius) -> (3,) candidate centre.

    Returns:
        (n, 3) centres whose bounding spheres are at least ``gap`` apart.
    """
    for _ in range(tries):
        centers = []
        for r in radii:
            c = sample_center(rng, r)
            if all(np.linalg.norm(c - q) >= r + rq + gap for q, rq in zip(centers, radii)):
                centers.append(c)
            else:
                break
        if len(centers) == len(radii):
            return np.stack(centers)
    raise RuntimeError("could not place the scene's primitives without overlap")


def _ball_sample(limit: float):
    """Centre sampler: uniform in the ball so that the primitive stays within radius ``limit``."""

    def sample(rng, r):
        while True:
            p = rng.uniform(-1.0, 1.0, 3)
            if np.linalg.norm(p) <= 1.0:
                return p * (limit - r)

    return sample


def _object_shapes(rng):
    """Sizes and rotations of the object scene's primitives (centres placed later)."""
    extra = "sphere" if rng.random() < 0.5 else "box"
    parts = [
        ("sphere", dict(radius=rng.uniform(0.32, 0.45), rotation=random_rotation(rng))),
        ("box", dict(half=rng.uniform(0.18, 0.32, 3), rotation=random_rotation(rng))),
        ("torus", dict(major=rng.uniform(0.32, 0.42), minor=rng.uniform(0.09, 0.14), rotation=random_rotation(rng))),
        (extra, dict(radius=rng.uniform(0.15, 0.24), rotation=random_rotation(rng)) if extra == "sphere"
         else dict(half=rng.uniform(0.1, 0.18, 3), rotation=random_rotation(rng))),
    ]
    return parts


_BUILD = {"sphere": Sphere, "box": Box, "torus": Torus}


def _bound(kind, params) -> float:
    return {"sphere": lambda p: p["radius"], "box": lambda p: float(np.linalg.norm(p["half"])),
            "torus": lambda p: p["major"] + p["minor"]}[kind](params)


def _materials(kinds, rng):
    """One material per primitive kind, texture kinds drawn without repetition among the first four."""
    tex_kinds = list(rng.permutation(["checker", "stripes", "noise", "image"]))
    mats = []
    for i, kind in enumerate(kinds):
        tk = tex_kinds[i % 4]
        mats.append(Material(_texture(tk, kind, rng), specular=rng.uniform(0.1, 0.3),
                             shininess=float(rng.choice([16.0, 32.0, 64.0]))))
    return mats


def object_spec(seed: int = 0) -> SceneSpec:
    """The "object" scene spec for ``seed``: primitives within radius 1.2 of the origin, white background."""
    rng = np.random.default_rng([seed, 1])
    parts = _object_shapes(rng)
    radii = [_bound(k, p) for k, p in parts]
    centers = _place(radii, _ball_sample(OBJECT_CONTENT_RADIUS), rng)
    shapes = tuple(_BUILD[k](center=c, **p) for (k, p), c in zip(parts, centers))
    kinds = [k for k, _ in parts]
    lights = (Light([0.5, 0.3, 0.8], 0.75), Light([-0.6, -0.5, 0.25], 0.3))
    return SceneSpec("object", shapes, tuple(_materials(kinds, rng)), tuple(kinds), lights, ambient=0.25,
                     background=np.ones(3), seed=seed)


def _forward_sample(slots):
    """Centre sampler of the forward scene: z in [3.0, 5.2], then (x, y) inside the central view.

    ``slots`` are fractions of the horizontal room at that depth (left / centre / right), so every
    bounding sphere stays inside a 58 x 45 degree frustum of the central camera.
    """
    it = iter(slots)

    def sample(rng, r):
        z = rng.uniform(3.0, 5.2)
        xlim = max(0.95 * z * 0.555 - r, 0.0)
        ylim = max(0.95 * z * 0.42 - r, 0.0)
        x = np.clip(next(it) * xlim + rng.uniform(-0.15, 0.15), -xlim, xlim)
        return np.array([x, 0.8 * rng.uniform(-ylim, ylim), z])

    return sample


def forward_spec(seed: int = 0, wall_half: float = 12.0) -> SceneSpec:
    """The "forward" scene spec for ``seed``: three primitives before a textured wall at z = 7.5.

    Args:
        seed: layout / texture seed. wall_half: half size of the square wall (it must fill every view).
    """
    rng = np.random.default_rng([seed, 2])
    parts = [
        ("sphere", dict(radius=rng.uniform(0.6, 0.8), rotation=random_rotation(rng))),
        ("box", dict(half=rng.uniform(0.38, 0.55, 3), rotation=random_rotation(rng))),
        ("torus", dict(major=rng.uniform(0.55, 0.7), minor=rng.uniform(0.17, 0.24), rotation=random_rotation(rng))),
    ]
    radii = [_bound(k, p) for k, p in parts]
    centers = _place_forward(radii, rng)
    shapes = [_BUILD[k](center=c, **p) for (k, p), c in zip(parts, centers)]
    kinds = [k for k, _ in parts]
    mats = _materials(kinds, rng)
    tile = wall_half / 6.4  # 64-texel tiles, 5 texels per world unit (~2.5 pixels per texel at 100 px)
    if rng.random() < 0.75:
        image = str(rng.choice(COLOR_IMAGES + ("brick", "gravel")))
        wall_tex = Texture("image", _colors(rng), (tile, tile), image=image, texels=64)
    else:
        wall_tex = Texture("noise", _colors(rng), (tile, tile), seed=int(rng.integers(0, 2**31 - 1)), cells=12)
    shapes.append(Rectangle(center=[0.0, 0.0, FORWARD_WALL_Z], half=[wall_half, wall_half]))
    mats.append(Material(wall_tex, specular=0.05, shininess=16.0))
    lights = (Light([0.3, -0.8, -0.6], 0.7), Light([-0.6, -0.2, -0.8], 0.3))
    return SceneSpec("forward", tuple(shapes), tuple(mats), tuple(kinds) + ("wall",), lights, ambient=0.3,
                     background=None, seed=seed)


def _place_forward(radii, rng):
    """Centres of the forward scene's primitives: a random left/centre/right order, then rejection."""
    for _ in range(2000):
        slots = rng.permutation([-0.8, 0.0, 0.8])
        try:
            return _place(radii, _forward_sample(slots), rng, tries=1)
        except RuntimeError:
            continue
    raise RuntimeError("could not place the forward scene's primitives without overlap")


def object_cameras(views: int, test_views: int, width: int, height: int):
    """Blender-like cameras: train then test views on a sphere band of radius 4 around the origin.

    Returns:
        K (N, 3, 3), c2w (N, 4, 4) with N = views + test_views; test azimuths are phase-shifted.
    """
    f = cameras.focal_from_fov(width, OBJECT_CAMERA_ANGLE_X)
    K = cameras.intrinsics(f, f, 0.5 * width, 0.5 * height)
    poses = [cameras.sphere_poses(views, OBJECT_RADIUS)]
    if test_views:
        poses.append(cameras.sphere_poses(test_views, OBJECT_RADIUS, phase=OBJECT_TEST_PHASE))
    c2w = np.concatenate(poses)
    return np.broadcast_to(K, (c2w.shape[0], 3, 3)).copy(), c2w


def forward_cameras(n: int, width: int, height: int, seed: int = 0):
    """LLFF-like cameras on a jittered grid in the z = 0 plane, looking along +z (rotations jittered <= 1 degree).

    Returns:
        K (n, 3, 3), c2w (n, 4, 4), in row-major grid order.
    """
    rng = np.random.default_rng([seed, 3])
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    hx, hy = FORWARD_GRID_HALF
    xs = np.linspace(-hx, hx, cols) if cols > 1 else np.zeros(1)
    ys = np.linspace(-hy, hy, rows) if rows > 1 else np.zeros(1)
    sx = 2 * hx / max(cols - 1, 1)
    sy = 2 * hy / max(rows - 1, 1)
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    centers = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], -1)[:n]
    centers[:, 0] += rng.uniform(-0.25, 0.25, n) * sx
    centers[:, 1] += rng.uniform(-0.25, 0.25, n) * sy
    c2w = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        axis = rng.normal(size=3)
        c2w[i, :3, :3] = rotation_matrix(axis, np.deg2rad(rng.uniform(0.0, 1.0)))
    c2w[:, :3, 3] = centers
    f = FORWARD_FOCAL_SCALE * width
    K = cameras.intrinsics(f, f, 0.5 * width, 0.5 * height)
    return np.broadcast_to(K, (n, 3, 3)).copy(), c2w


def _wall_half_needed(K, c2w, width, height) -> float:
    """Half size of a wall at z = FORWARD_WALL_Z that the corner rays of every view hit, with a 25% margin."""
    corners = np.array([[0.0, 0.0], [width, 0.0], [0.0, height], [width, height]])
    o, d = cameras.pixel_rays(K[:, None], c2w[:, None], corners[None])
    t = (FORWARD_WALL_Z - o[..., 2]) / d[..., 2]
    p = o + t[..., None] * d
    return 1.25 * float(np.max(np.abs(p[..., :2])))


def _split_ids(name, views, test_views):
    """(n_total, train_ids, test_ids) of a built-in scene (see :func:`make_scene`)."""
    if name == "object":
        tv = 25 if test_views is None else int(test_views)
        return views + tv, np.arange(views), np.arange(views, views + tv)
    if test_views is None:
        ids = np.arange(views)
        test = ids[::8]
        return views, np.setdiff1d(ids, test), test
    n = views + int(test_views)
    test = np.unique(np.round(np.linspace(0, n - 1, int(test_views))).astype(np.int64))
    return n, np.setdiff1d(np.arange(n), test), test


def _content_bbox(K, c2w, depth, mask):
    """(2, 3) box of all pixel-centre hit points, padded by 5% of its size."""
    h, w = depth.shape[1:]
    pts = []
    for i in range(c2w.shape[0]):
        o, d = cameras.pixel_rays(K[i], c2w[i], cameras.pixel_centers(h, w))
        pts.append((o + depth[i][..., None] * d)[mask[i]])
    pts = np.concatenate(pts)
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.05 * (hi - lo)
    return np.stack([lo - pad, hi + pad])


def check_args(name, width, height, views, test_views, supersample):
    if name not in BUILTIN_SCENES:
        raise ValueError(f"unknown synthetic scene {name!r}; expected one of {BUILTIN_SCENES}")
    for label, v in (("width", width), ("height", height), ("views", views), ("supersample", supersample)):
        if int(v) != v or v < 1:
            raise ValueError(f"{label} must be an integer >= 1, got {v!r}")
    if test_views is not None and (int(test_views) != test_views or test_views < 0):
        raise ValueError(f"test_views must be a non-negative integer or None, got {test_views!r}")


def make_static_scene(name: str, *, width: int = 100, height: int = 100, views: int = 100,
                      test_views: int | None = None, seed: int = 0, supersample: int = 2) -> Scene:
    """Render the built-in "object" or "forward" scene exactly (see :func:`.make.make_scene`).

    Returns:
        A :class:`~frugal_jax.data.scene.Scene` (fmt "synthetic"; val_ids = test_ids) whose meta holds
        "depth_z" (N, H, W), "normals" (N, H, W, 3), "mesh" (trimesh.Trimesh), "seed" and "spec".
    """
    check_args(name, width, height, views, test_views, supersample)
    if name not in STATIC_SCENES:
        raise ValueError(f"{name!r} is not a static scene; expected one of {STATIC_SCENES}")
    n, train_ids, test_ids = _split_ids(name, views, test_views)
    if name == "object":
        spec = object_spec(seed)
        K, c2w = object_cameras(views, n - views, width, height)
    else:
        K, c2w = forward_cameras(n, width, height, seed)
        spec = forward_spec(seed, wall_half=max(12.0, _wall_half_needed(K, c2w, width, height)))
    out = render_views(spec, K, c2w, height, width, supersample)
    if name == "object":
        near, far = 2.0, 6.0
        bbox = np.array([[-1.5] * 3, [1.5] * 3])
    else:
        near = 0.9 * float(out["depth_z"][out["mask"]].min())
        far = 1.1 * float(out["depth"][out["mask"]].max())
        bbox = _content_bbox(K, c2w, out["depth"], out["mask"])
    meta = {"depth_z": out["depth_z"].astype(np.float32), "normals": out["normals"].astype(np.float32),
            "mesh": scene_mesh(spec), "seed": seed, "spec": spec}
    if name == "object":
        meta["camera_angle_x"] = OBJECT_CAMERA_ANGLE_X
    return Scene(images=out["rgb"].astype(np.float32), intrinsics=K, c2w=c2w, near=near, far=far,
                 train_ids=train_ids, val_ids=test_ids.copy(), test_ids=test_ids, bbox=bbox,
                 masks=out["alpha"].astype(np.float32), depth=out["depth"].astype(np.float32),
                 background=None if spec.background is None else np.asarray(spec.background, dtype=np.float32),
                 ndc=name == "forward", name=name, fmt="synthetic", meta=meta)
