"""Pinhole cameras, rays, NDC and trajectories.

The one convention inside frugal_jax (loaders convert to it):

* **OpenCV camera axes**: x right, y down, z forward (the camera looks along +z).
* Poses are **camera-to-world** 4x4 matrices ``c2w`` (rotation columns are the
  camera axes in world coordinates, last column the camera centre).
* Intrinsics are 3x3 matrices ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
* Pixel ``(row, col)`` has its centre at ``(u, v) = (col + 0.5, row + 0.5)``.
* Ray directions are unit vectors, so the ray parameter ``t`` is the distance
  along the ray; z-depth is ``t * dot(d, forward)``.

Blender and LLFF store OpenGL axes (x right, y up, z backward): their c2w
matrices become ours by :func:`opengl_to_opencv`.

Functions work on NumPy arrays (float64, for scene generation and oracles) and
on JAX arrays (inside jitted code) alike: the array module follows the input.
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp

_GL_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])


def _xp(*arrays):
    """NumPy for NumPy/float inputs, jax.numpy as soon as one input is a JAX array."""
    return np if all(isinstance(a, (np.ndarray, float, int, np.generic)) for a in arrays) else jnp


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The 3x3 pinhole matrix K."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def focal_from_fov(size: float, fov: float) -> float:
    """Focal length in pixels from an image size and the full field of view (radians)."""
    return 0.5 * size / np.tan(0.5 * fov)


def opengl_to_opencv(c2w):
    """Convert an OpenGL-axes c2w (..., 4, 4) or (..., 3, 4) to OpenCV axes; it is its own inverse."""
    xp = _xp(c2w)
    flip = xp.asarray(_GL_FLIP[: c2w.shape[-1], : c2w.shape[-1]], dtype=c2w.dtype)
    return c2w @ flip


def to_homogeneous(c2w: np.ndarray) -> np.ndarray:
    """(..., 3, 4) -> (..., 4, 4) by appending [0, 0, 0, 1]."""
    if c2w.shape[-2:] == (4, 4):
        return c2w
    bottom = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), c2w.shape[:-2] + (1, 4))
    return np.concatenate([c2w, bottom], axis=-2)


def pixel_centers(height: int, width: int) -> np.ndarray:
    """(H, W, 2) pixel centres (u, v) = (col + 0.5, row + 0.5)."""
    v, u = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    return np.stack([u, v], axis=-1)


def pixel_rays(K, c2w, uv):
    """World-space rays through image points.

    Args:
        K: (..., 3, 3) intrinsics.
        c2w: (..., 4, 4) or (..., 3, 4) camera-to-world, OpenCV axes.
        uv: (..., 2) image points in pixels (pixel centres at +0.5).

    Returns:
        origins (..., 3) and unit directions (..., 3).
    """
    xp = _xp(K, c2w, uv)
    x = (uv[..., 0] - K[..., 0, 2]) / K[..., 0, 0]
    y = (uv[..., 1] - K[..., 1, 2]) / K[..., 1, 1]
    d_cam = xp.stack([x, y, xp.ones_like(x)], axis=-1)
    d_world = xp.einsum("...ij,...j->...i", c2w[..., :3, :3], d_cam)
    d_world = d_world / xp.linalg.norm(d_world, axis=-1, keepdims=True)
    origins = xp.broadcast_to(c2w[..., :3, 3], d_world.shape)
    return origins, d_world


def world_to_camera(c2w):
    """Invert a rigid c2w (..., 4, 4) into w2c."""
    xp = _xp(c2w)
    R = c2w[..., :3, :3]
    t = c2w[..., :3, 3]
    Rt = xp.swapaxes(R, -1, -2)
    top = xp.concatenate([Rt, -xp.einsum("...ij,...j->...i", Rt, t)[..., None]], axis=-1)
    bottom = xp.broadcast_to(xp.asarray([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4))
    return xp.concatenate([top, bottom], axis=-2)


def project(points, K, c2w):
    """Project world points into a camera.

    Args:
        points: (..., 3) world points.
        K: (3, 3) intrinsics. c2w: (4, 4) pose.

    Returns:
        uv (..., 2) in pixels and z (...) the camera-space depth (<= 0 means behind).
    """
    xp = _xp(points, K, c2w)
    w2c = world_to_camera(c2w)
    p = points @ w2c[:3, :3].T + w2c[:3, 3]
    z = p[..., 2]
    safe_z = xp.where(xp.abs(z) > 1e-12, z, 1e-12)
    u = K[0, 0] * p[..., 0] / safe_z + K[0, 2]
    v = K[1, 1] * p[..., 1] / safe_z + K[1, 2]
    return xp.stack([u, v], axis=-1), z


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """c2w (4, 4) of a camera at ``eye`` looking at ``target`` with image-up ~ ``up``.

    A degenerate ``up`` (parallel to the viewing direction) is replaced by the
    world axis least aligned with it; ``eye == target`` is refused.
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    forward = target - eye
    n = np.linalg.norm(forward)
    if not n > 1e-12:
        raise ValueError(f"look_at: eye {eye.tolist()} equals target; the view direction is undefined")
    forward = forward / n
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9 * max(np.linalg.norm(up), 1e-300):
        up = np.eye(3)[np.argmin(np.abs(forward))]
        right = np.cross(forward, up)
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, forward, eye
    return c2w


def sphere_poses(n: int, radius: float, target=(0.0, 0.0, 0.0), min_elevation: float = 0.1,
                 max_elevation: float = 1.2, up=(0.0, 0.0, 1.0), phase: float = 0.0) -> np.ndarray:
    """(n, 4, 4) cameras on a sphere band looking at ``target``.

    Elevations (radians above the xy-plane) are spread evenly in sin(elevation)
    between the bounds and azimuths follow the golden angle (a Fibonacci spiral),
    so any n gives near-uniform coverage.
    """
    i = np.arange(n) + 0.5
    s = np.sin(min_elevation) + (np.sin(max_elevation) - np.sin(min_elevation)) * i / n
    elev = np.arcsin(s)
    azim = phase + i * np.pi * (3.0 - np.sqrt(5.0))
    target = np.asarray(target, dtype=np.float64)
    eyes = target + radius * np.stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)], -1)
    return np.stack([look_at(e, target, up) for e in eyes])


def average_pose(c2ws: np.ndarray) -> np.ndarray:
    """Mean camera of (N, 4, 4) poses: mean centre, mean forward, mean down, re-orthonormalised."""
    centre = c2ws[:, :3, 3].mean(0)
    forward = c2ws[:, :3, 2].sum(0)
    down = c2ws[:, :3, 1].sum(0)
    forward = forward / np.linalg.norm(forward)
    right = np.cross(down, forward)
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = right, down, forward, centre
    return out


def _spiral_frame(c2ws: np.ndarray, near: float, far: float, radius_percentile: float):
    """Mean camera, per-axis radii (percentile of camera offsets in its frame) and LLFF focus point."""
    avg = average_pose(c2ws)
    offsets = (c2ws[:, :3, 3] - avg[:3, 3]) @ avg[:3, :3]
    radii = np.percentile(np.abs(offsets), radius_percentile, axis=0)
    focus = 1.0 / ((1.0 - 0.75) / (0.9 * near) + 0.75 / (5.0 * far))
    return avg, radii, avg[:3, 3] + focus * avg[:3, 2]


def spiral_poses(c2ws: np.ndarray, near: float, far: float, n_frames: int = 120, n_rotations: float = 2.0,
                 zrate: float = 0.5, radius_scale: float = 1.0, radius_percentile: float = 90.0) -> np.ndarray:
    """LLFF-style spiral of (n_frames, 4, 4) poses around the mean of forward-facing cameras.

    The focus depth is the LLFF rule ``1 / ((1 - 0.75) / (0.9 near) + 0.75 / (5 far))``
    and the radii the given percentile of camera offsets in the mean camera's frame.
    """
    avg, radii, target = _spiral_frame(c2ws, near, far, radius_percentile)
    radii = radii * radius_scale
    poses = []
    for theta in np.linspace(0.0, 2.0 * np.pi * n_rotations, n_frames, endpoint=False):
        local = radii * np.array([np.cos(theta), -np.sin(theta), -np.sin(theta * zrate)])
        eye = avg[:3, 3] + avg[:3, :3] @ local
        poses.append(look_at(eye, target, up=-avg[:3, 1]))
    return np.stack(poses)


def random_spiral_poses(c2ws: np.ndarray, near: float, far: float, n: int, rng: np.random.Generator,
                        radius_scale: float = 1.0, radius_percentile: float = 90.0) -> np.ndarray:
    """(n, 4, 4) random poses in the spiral's box: offsets ``U(-1, 1) * radii`` per axis of the mean
    camera, every camera looking at the spiral's focus point (FrugalNeRF's unseen poses)."""
    avg, radii, target = _spiral_frame(c2ws, near, far, radius_percentile)
    local = rng.uniform(-1.0, 1.0, size=(n, 3)) * radii * radius_scale
    eyes = avg[:3, 3] + local @ avg[:3, :3].T
    return np.stack([look_at(e, target, up=-avg[:3, 1]) for e in eyes])


def jittered_sphere_poses(c2ws: np.ndarray, centre, n: int, rng: np.random.Generator,
                          spread: float = 0.25) -> np.ndarray:
    """(n, 4, 4) poses near inward-facing cameras: a random training camera's direction from ``centre``
    turned by Gaussian noise of ``spread`` radians, at a radius drawn between the cameras' radii,
    looking at ``centre`` with the cameras' mean up."""
    centre = np.asarray(centre, dtype=np.float64)
    rel = c2ws[:, :3, 3] - centre
    radii = np.linalg.norm(rel, axis=-1)
    dirs = rel / radii[:, None]
    pick = rng.integers(0, len(c2ws), size=n)
    d = dirs[pick] + spread * rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    r = rng.uniform(radii.min(), radii.max(), size=n)
    up = -c2ws[:, :3, 1].mean(0)
    return np.stack([look_at(centre + ri * di, centre, up=up) for ri, di in zip(r, d)])


def ndc_rays(origins, directions, focal_x, focal_y, width, height, near):
    """Map forward-facing rays (camera looks along +z) to normalised device coordinates.

    NDC point of camera-space p: ``(2 fx / W * x / z, 2 fy / H * y / z, 1 - 2 near / z)``;
    z in [near, inf) maps to [-1, 1). Origins are first moved to the z = near plane.
    The NDC ray is parameterised by t' in [0, 1] from near to infinity.

    Rays parallel to the image plane (|d_z| < 1e-9) have no NDC image; d_z is nudged to +-1e-9 so
    their NDC origins are huge but finite (far outside [-1, 1]^3), with finite gradients.

    Returns:
        NDC origins (..., 3) and NDC directions (..., 3) (not unit).
    """
    xp = _xp(origins, directions)
    ax, ay = 2.0 * focal_x / width, 2.0 * focal_y / height
    dx, dy, dz = directions[..., 0], directions[..., 1], directions[..., 2]
    # A ray parallel to the image plane (dz = 0) never reaches z = near: its NDC origin is at
    # infinity. As in ray_aabb, |dz| < 1e-9 is nudged to +-1e-9 (a huge but finite NDC origin).
    dz = xp.where(xp.abs(dz) < 1e-9, xp.where(dz < 0, -1e-9, 1e-9), dz)
    t = (near - origins[..., 2]) / dz
    ox, oy, oz = origins[..., 0] + t * dx, origins[..., 1] + t * dy, origins[..., 2] + t * dz
    o_ndc = xp.stack([ax * ox / oz, ay * oy / oz, 1.0 - 2.0 * near / oz], axis=-1)
    # dx/dz - ox/oz without cancellation: ox dz = o0x dz + t dx dz and oz - t dz = o0z give
    # (dx o0z - o0x dz) / (dz oz) (the difference of two ~1/dz terms would lose every digit).
    o0x, o0y, o0z = origins[..., 0], origins[..., 1], origins[..., 2]
    d_ndc = xp.stack([ax * (dx * o0z - o0x * dz) / (dz * oz), ay * (dy * o0z - o0y * dz) / (dz * oz),
                      2.0 * near / oz], axis=-1)
    return o_ndc, d_ndc


def ndc_to_world(points, focal_x, focal_y, width, height, near):
    """Invert :func:`ndc_rays`' point map: NDC points (..., 3) with z < 1 -> points of the frame the
    rays were given in, z = 2 near / (1 - z_ndc), x = x_ndc z W / (2 fx), y = y_ndc z H / (2 fy)."""
    xp = _xp(points)
    z = 2.0 * near / (1.0 - points[..., 2])
    return xp.stack([points[..., 0] * z * width / (2.0 * focal_x), points[..., 1] * z * height / (2.0 * focal_y), z],
                    axis=-1)


def ndc_to_depth(z_ndc, near):
    """Camera z-depth of an NDC z coordinate: z = 2 near / (1 - z_ndc)."""
    return 2.0 * near / (1.0 - z_ndc)
