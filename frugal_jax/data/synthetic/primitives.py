"""Exact ray-primitive intersection in float64 NumPy.

Every primitive is a small frozen dataclass (plain data: centre, rotation,
sizes) with three methods:

* ``intersect(origins, directions, t_min)`` -> :class:`Hit` with the first hit
  distance ``t`` (``inf`` on a miss), the unit outward normal in world space and
  surface coordinates ``uv`` for texturing;
* ``sdf(points)``: the exact (signed, for solids) Euclidean distance;
* ``bounding_sphere()``: a sphere enclosing the primitive, for culling rays.

``rotation`` is always world-from-local (its columns are the local axes in
world coordinates). Directions must be unit vectors, so ``t`` is a distance.
Open surfaces (plane, rectangle) are two-sided: their normal faces the ray.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

TWO_PI = 2.0 * np.pi
_TINY_DIR = 1e-12  # direction components below this are nudged (slab / plane divisions)


class Hit(NamedTuple):
    """First intersections of a batch of rays.

    Attributes:
        t: (...,) ray distance to the hit, ``inf`` where the ray misses.
        normal: (..., 3) unit outward normal (world space), zeros on a miss.
        uv: (..., 2) surface coordinates (primitive-specific, see each class).
    """

    t: np.ndarray
    normal: np.ndarray
    uv: np.ndarray


def rotation_matrix(axis, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) uniformly random rotation from a normalised Gaussian quaternion."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def dot(a, b) -> np.ndarray:
    """Row-wise dot product of (..., 3) arrays (einsum: faster than sum(a * b, -1))."""
    return np.einsum("...i,...i->...", a, b)


def _vec3(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).reshape(3)


def _rot(x) -> np.ndarray:
    r = np.asarray(x, dtype=np.float64).reshape(3, 3)
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-9) or np.linalg.det(r) < 0:
        raise ValueError("rotation must be a proper orthonormal 3x3 matrix")
    return r


def _to_local(points, center, rotation):
    """World points (..., 3) -> local coordinates R^T (p - c)."""
    return (points - center) @ rotation


def _dir_to_local(directions, rotation):
    return directions @ rotation


def _dir_to_world(v, rotation):
    return v @ rotation.T


def _nudge(d):
    """Replace components of magnitude < _TINY_DIR by +-_TINY_DIR (keeps the sign, avoids 0/0)."""
    small = np.abs(d) < _TINY_DIR
    return np.where(small, np.where(d < 0, -_TINY_DIR, _TINY_DIR), d)


def _miss_like(origins):
    shape = origins.shape[:-1]
    return Hit(np.full(shape, np.inf), np.zeros(shape + (3,)), np.zeros(shape + (2,)))


def ray_sphere_interval(origins, directions, center, radius):
    """Entry and exit distances of rays through a sphere (both ``inf`` on a miss).

    Uses the cancellation-free root pair ``q`` and ``c / q``.

    Args:
        origins, directions: (..., 3), unit directions. center: (3,). radius: float.

    Returns:
        t_enter (...,), t_exit (...,) (t_enter may be negative: origin inside or past).
    """
    oc = origins - center
    b = dot(oc, directions)
    c = dot(oc, oc) - radius * radius
    disc = b * b - c
    hit = disc >= 0.0
    sq = np.sqrt(np.where(hit, disc, 0.0))
    q = -b - np.where(b >= 0.0, sq, -sq)  # same sign as -b, never cancels
    q_safe = np.where(q == 0.0, 1.0, q)
    r1 = np.where(q == 0.0, 0.0, q)
    r2 = np.where(q == 0.0, 0.0, c / q_safe)
    t0, t1 = np.minimum(r1, r2), np.maximum(r1, r2)
    return np.where(hit, t0, np.inf), np.where(hit, t1, np.inf)


def _first_positive(t0, t1, t_min):
    """Smallest of (t0, t1) that exceeds t_min, else inf (t0 <= t1)."""
    return np.where(t0 > t_min, t0, np.where(t1 > t_min, t1, np.inf))


@dataclasses.dataclass(frozen=True, eq=False)
class Sphere:
    """Solid sphere. uv: longitude / colatitude in the local frame, both in [0, 1].

    Attributes:
        center: (3,) world centre. radius: float.
        rotation: (3, 3) world-from-local; orients the texture (poles on local z).
    """

    center: np.ndarray
    radius: float
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        object.__setattr__(self, "center", _vec3(self.center))
        object.__setattr__(self, "radius", float(self.radius))
        object.__setattr__(self, "rotation", _rot(self.rotation))

    def bounding_sphere(self):
        """(center (3,), radius) of an enclosing sphere."""
        return self.center, self.radius

    def sdf(self, points):
        """(...,) signed distance of world points (..., 3)."""
        return np.linalg.norm(points - self.center, axis=-1) - self.radius

    def intersect(self, origins, directions, t_min: float = 1e-9) -> Hit:
        """First hits of rays (..., 3) with unit directions; see :class:`Hit`."""
        t0, t1 = ray_sphere_interval(origins, directions, self.center, self.radius)
        t = _first_positive(t0, t1, t_min)
        hit = np.isfinite(t)
        tt = np.where(hit, t, 0.0)
        p = origins + tt[..., None] * directions - self.center
        n = p / np.linalg.norm(np.where(hit[..., None], p, 1.0), axis=-1, keepdims=True)
        n = np.where(hit[..., None], n, 0.0)
        q = _dir_to_local(n, self.rotation)
        u = np.arctan2(q[..., 1], q[..., 0]) / TWO_PI + 0.5
        v = np.arccos(np.clip(q[..., 2], -1.0, 1.0)) / np.pi
        return Hit(t, n, np.stack([u, v], axis=-1))


@dataclasses.dataclass(frozen=True, eq=False)
class Box:
    """Solid box, possibly rotated. uv: the two in-face coordinates mapped to [0, 1] per face.

    Attributes:
        center: (3,) world centre. half: (3,) half extents along the local axes.
        rotation: (3, 3) world-from-local.
    """

    center: np.ndarray
    half: np.ndarray
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        object.__setattr__(self, "center", _vec3(self.center))
        object.__setattr__(self, "half", _vec3(self.half))
        object.__setattr__(self, "rotation", _rot(self.rotation))
        if np.any(self.half <= 0):
            raise ValueError(f"Box half extents must be positive, got {self.half.tolist()}")

    def bounding_sphere(self):
        return self.center, float(np.linalg.norm(self.half))

    def sdf(self, points):
        """(...,) exact signed distance of world points (..., 3)."""
        q = np.abs(_to_local(points, self.center, self.rotation)) - self.half
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        return outside + inside

    def intersect(self, origins, directions, t_min: float = 1e-9) -> Hit:
        """First hits (slab method in the local frame); see :class:`Hit`."""
        o = _to_local(origins, self.center, self.rotation)
        d = _nudge(_dir_to_local(directions, self.rotation))
        ta = (-self.half - o) / d
        tb = (self.half - o) / d
        t_lo, t_hi = np.minimum(ta, tb), np.maximum(ta, tb)
        t_near, t_far = np.max(t_lo, axis=-1), np.min(t_hi, axis=-1)
        ax_near, ax_far = np.argmax(t_lo, axis=-1), np.argmin(t_hi, axis=-1)
        valid = (t_near <= t_far) & (t_far > t_min)
        enter = t_near > t_min
        t = np.where(valid, np.where(enter, t_near, t_far), np.inf)
        axis = np.where(enter, ax_near, ax_far)
        tt = np.where(valid, t, 0.0)
        p = o + tt[..., None] * d
        onehot = np.arange(3) == axis[..., None]
        side = np.sign(np.take_along_axis(p, axis[..., None], axis=-1))
        side = np.where(side == 0.0, 1.0, side)
        n_local = np.where(onehot, side, 0.0)
        n = np.where(valid[..., None], _dir_to_world(n_local, self.rotation), 0.0)
        a1, a2 = (axis + 1) % 3, (axis + 2) % 3
        scaled = 0.5 * (p / self.half + 1.0)
        u = np.take_along_axis(scaled, a1[..., None], axis=-1)[..., 0]
        v = np.take_along_axis(scaled, a2[..., None], axis=-1)[..., 0]
        uv = np.clip(np.stack([u, v], axis=-1), 0.0, 1.0)
        return Hit(t, n, np.where(valid[..., None], uv, 0.0))


def _plane_hit(origins, directions, center, rotation, t_min):
    """Shared plane intersection: t (inf when parallel / behind), local (x, y), normal facing the ray."""
    normal = rotation[:, 2]
    denom = directions @ normal
    dist = center @ normal - origins @ normal
    ok = np.abs(denom) > _TINY_DIR
    t = np.where(ok, dist / np.where(ok, denom, 1.0), np.inf)
    t = np.where(t > t_min, t, np.inf)
    tt = np.where(np.isfinite(t), t, 0.0)
    local = _to_local(origins + tt[..., None] * directions, center, rotation)
    facing = np.where(denom > 0.0, -1.0, 1.0)[..., None] * normal
    return t, local[..., :2], facing


@dataclasses.dataclass(frozen=True, eq=False)
class Plane:
    """Infinite two-sided plane through ``center`` with normal ``rotation[:, 2]``.

    uv: the raw local (x, y) coordinates in world units (textures repeat them).
    """

    center: np.ndarray
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        object.__setattr__(self, "center", _vec3(self.center))
        object.__setattr__(self, "rotation", _rot(self.rotation))

    def bounding_sphere(self):
        return self.center, np.inf

    def sdf(self, points):
        """(...,) signed distance, positive on the +normal side."""
        return np.sum((points - self.center) * self.rotation[:, 2], axis=-1)

    def intersect(self, origins, directions, t_min: float = 1e-9) -> Hit:
        t, xy, n = _plane_hit(origins, directions, self.center, self.rotation, t_min)
        hit = np.isfinite(t)[..., None]
        return Hit(t, np.where(hit, n, 0.0), np.where(hit, xy, 0.0))


@dataclasses.dataclass(frozen=True, eq=False)
class Rectangle:
    """Two-sided rectangle |x| <= half[0], |y| <= half[1] in its local xy-plane.

    uv: local (x, y) mapped to [0, 1]^2 over the rectangle.

    Attributes:
        center: (3,). half: (2,) half sizes. rotation: (3, 3), column 2 the normal.
    """

    center: np.ndarray
    half: np.ndarray
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        object.__setattr__(self, "center", _vec3(self.center))
        object.__setattr__(self, "half", np.asarray(self.half, dtype=np.float64).reshape(2))
        object.__setattr__(self, "rotation", _rot(self.rotation))
        if np.any(self.half <= 0):
            raise ValueError(f"Rectangle half sizes must be positive, got {self.half.tolist()}")

    def bounding_sphere(self):
        return self.center, float(np.linalg.norm(self.half))

    def sdf(self, points):
        """(...,) unsigned distance of world points to the rectangle."""
        p = _to_local(points, self.center, self.rotation)
        q = np.maximum(np.abs(p[..., :2]) - self.half, 0.0)
        return np.sqrt(np.sum(q * q, axis=-1) + p[..., 2] ** 2)

    def intersect(self, origins, directions, t_min: float = 1e-9) -> Hit:
        t, xy, n = _plane_hit(origins, directions, self.center, self.rotation, t_min)
        inside = np.all(np.abs(xy) <= self.half, axis=-1)
        t = np.where(inside, t, np.inf)
        hit = np.isfinite(t)[..., None]
        uv = 0.5 * (xy / self.half + 1.0)
        return Hit(t, np.where(hit, n, 0.0), np.where(hit, uv, 0.0))


@dataclasses.dataclass(frozen=True, eq=False)
class Torus:
    """Solid torus around the local z axis: major radius R (tube centre), minor radius r.

    uv: u the angle around the axis, v the angle around the tube, both in [0, 1].
    Intersection: march the ray's chord through the bounding sphere with steps
    max(|SDF|, chord / max_steps) (the exact SDF never oversteps the surface) to
    bracket the first sign change, then bisect, so the hit's SDF residual is
    ~1e-15. Only grazing rays whose path inside the tube is shorter than
    chord / max_steps can be missed (sub-pixel at the default settings).

    Attributes:
        center: (3,). major, minor: radii (major > minor > 0). rotation: (3, 3).
        max_steps: step budget of the bracketing march along the bounding chord.
    """

    center: np.ndarray
    major: float
    minor: float
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    max_steps: int = 128

    def __post_init__(self):
        object.__setattr__(self, "center", _vec3(self.center))
        object.__setattr__(self, "major", float(self.major))
        object.__setattr__(self, "minor", float(self.minor))
        object.__setattr__(self, "rotation", _rot(self.rotation))
        if not self.major > self.minor > 0:
            raise ValueError(f"Torus needs major > minor > 0, got {self.major}, {self.minor}")

    def bounding_sphere(self):
        return self.center, (self.major + self.minor) * (1.0 + 1e-6)

    def _sdf_local(self, p):
        rho = np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2)
        return np.sqrt((rho - self.major) ** 2 + p[..., 2] ** 2) - self.minor

    def sdf(self, points):
        """(...,) exact signed distance of world points (..., 3)."""
        return self._sdf_local(_to_local(points, self.center, self.rotation))

    def implicit(self, points):
        """(...,) quartic implicit (|p|^2 + R^2 - r^2)^2 - 4 R^2 (x^2 + y^2) (zero on the surface)."""
        p = _to_local(points, self.center, self.rotation)
        s = np.sum(p * p, axis=-1) + self.major ** 2 - self.minor ** 2
        return s * s - 4.0 * self.major ** 2 * (p[..., 0] ** 2 + p[..., 1] ** 2)

    def _bracket(self, o, d, t_start, t_end):
        """First sign change of the SDF on [t_start, t_end] (flat arrays).

        Returns:
            lo, hi (n,) the bracket, found (n,) bool, inside0 (n,) whether t_start is inside.
        """
        n = t_start.shape[0]
        h_min = (t_end - t_start) / self.max_steps
        lo, hi = np.zeros(n), np.zeros(n)
        found = np.zeros(n, dtype=bool)
        t = t_start.copy()
        f = self._sdf_local(o + t[:, None] * d)
        inside0 = f < 0.0
        active = np.nonzero(t_start < t_end)[0]
        for _ in range(4 * self.max_steps):
            if active.size == 0:
                break
            step = np.maximum(np.abs(f[active]), h_min[active])
            t_new = np.minimum(t[active] + step, t_end[active])
            f_new = self._sdf_local(o[active] + t_new[:, None] * d[active])
            change = (f_new < 0.0) != inside0[active]
            idx = active[change]
            lo[idx], hi[idx], found[idx] = t[active][change], t_new[change], True
            t[active], f[active] = t_new, f_new
            active = active[~change & (t_new < t_end[active])]
        return lo, hi, found, inside0

    def _bisect(self, o, d, lo, hi, inside0, iters: int = 60):
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            f = self._sdf_local(o + mid[:, None] * d)
            same = (f < 0.0) == inside0
            lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
        return 0.5 * (lo + hi)

    def _normal_uv_local(self, p):
        rho = np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2)
        rho_safe = np.where(rho > 0.0, rho, 1.0)
        ring = np.stack([p[..., 0] / rho_safe, p[..., 1] / rho_safe, np.zeros_like(rho)], axis=-1) * self.major
        g = p - ring
        n = g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-300)
        u = np.arctan2(p[..., 1], p[..., 0]) / TWO_PI + 0.5
        v = np.arctan2(p[..., 2], rho - self.major) / TWO_PI + 0.5
        return n, np.stack([u, v], axis=-1)

    def intersect(self, origins, directions, t_min: float = 1e-9) -> Hit:
        """First hits of rays (..., 3); see :class:`Hit` and the class notes."""
        shape = origins.shape[:-1]
        o = _to_local(origins.reshape(-1, 3), self.center, self.rotation)
        d = _dir_to_local(directions.reshape(-1, 3), self.rotation)
        # a slightly larger bound: the torus touches R + r along its equator, where the march
        # must start strictly outside
        bound = (self.major + self.minor) * (1.0 + 1e-6)
        t0, t1 = ray_sphere_interval(o, d, np.zeros(3), bound)
        t_start = np.maximum(t0, t_min)
        cand = np.nonzero(np.isfinite(t0) & (t1 > t_start))[0]
        t = np.full(o.shape[0], np.inf)
        normal = np.zeros((o.shape[0], 3))
        uv = np.zeros((o.shape[0], 2))
        if cand.size:
            oc, dc = o[cand], d[cand]
            ts, te = t_start[cand], t1[cand]
            lo, hi, found, inside0 = self._bracket(oc, dc, ts, te)
            k = np.nonzero(found)[0]
            th = self._bisect(oc[k], dc[k], lo[k], hi[k], inside0[k])
            n_loc, uv_k = self._normal_uv_local(oc[k] + th[:, None] * dc[k])
            ids = cand[k]
            t[ids], normal[ids], uv[ids] = th, _dir_to_world(n_loc, self.rotation), uv_k
        return Hit(t.reshape(shape), normal.reshape(shape + (3,)), uv.reshape(shape + (2,)))


PRIMITIVE_TYPES = (Sphere, Box, Plane, Rectangle, Torus)
