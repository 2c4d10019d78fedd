"""Analytic renderer of scene specs: exact ray casting plus local shading, float64 NumPy.

A spec (see :mod:`.scenes`) is plain data: ``shapes`` (primitives from
:mod:`.primitives`), parallel ``materials`` (texture, specular, shininess),
``lights`` (world-space directions towards the light, RGB intensity),
``ambient`` and ``background`` ((3,) or None for opaque scenes).

Shading: Lambert with the directional lights plus ambient, times the texture
albedo, plus a mild Blinn-Phong highlight; no shadows or interreflections;
colours clipped to [0, 1]. Pieces are separate (:func:`trace`,
:func:`shade`) so other code (extra views, transients) can reuse them on any
rays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ... import cameras
from .primitives import dot, ray_sphere_interval
from .textures import sample_texture


class RayHits(NamedTuple):
    """Closest hits of flat rays against a whole spec.

    Attributes:
        t: (R,) distance, ``inf`` on a miss. normal: (R, 3) unit outward normal, zeros on a miss.
        uv: (R, 2) surface coordinates. shape_id: (R,) index into spec.shapes, -1 on a miss.
    """

    t: np.ndarray
    normal: np.ndarray
    uv: np.ndarray
    shape_id: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """(R,) bool, whether the ray hit anything."""
        return self.shape_id >= 0


def _culled(shape, origins, directions, best_t, t_min):
    """Indices of rays whose bounding-sphere entry of ``shape`` can beat ``best_t``."""
    center, radius = shape.bounding_sphere()
    if not np.isfinite(radius):
        return np.arange(origins.shape[0])
    t0, t1 = ray_sphere_interval(origins, directions, center, radius)
    return np.nonzero(np.isfinite(t0) & (t1 > t_min) & (t0 < best_t))[0]


def trace(spec, origins, directions, t_min: float = 1e-9) -> RayHits:
    """Closest intersection of rays with every shape of ``spec``.

    Args:
        spec: scene spec (``spec.shapes``). origins, directions: (R, 3), unit directions.
        t_min: hits at or below this distance are ignored.

    Returns:
        :class:`RayHits` of the R rays.
    """
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    n = o.shape[0]
    best = RayHits(np.full(n, np.inf), np.zeros((n, 3)), np.zeros((n, 2)), np.full(n, -1, dtype=np.int64))
    rays = _scene_culled(spec.shapes, o, d, t_min)
    o, d = o[rays], d[rays]
    t = best.t[rays]
    for i, shape in enumerate(spec.shapes):
        cand = _culled(shape, o, d, t, t_min)
        if cand.size == 0:
            continue
        hit = shape.intersect(o[cand], d[cand], t_min)
        closer = hit.t < t[cand]
        local, ids = cand[closer], rays[cand[closer]]
        t[local] = hit.t[closer]
        best.t[ids], best.normal[ids], best.uv[ids] = hit.t[closer], hit.normal[closer], hit.uv[closer]
        best.shape_id[ids] = i
    return best


def _scene_culled(shapes, origins, directions, t_min):
    """Indices of rays that meet a sphere enclosing every shape (all rays if one is unbounded)."""
    bounds = [s.bounding_sphere() for s in shapes]
    if not bounds or not all(np.isfinite(r) for _, r in bounds):
        return np.arange(origins.shape[0])
    centers = np.stack([c for c, _ in bounds])
    center = 0.5 * (centers.min(0) + centers.max(0))
    radius = max(np.linalg.norm(c - center) + r for c, r in bounds)
    t0, t1 = ray_sphere_interval(origins, directions, center, radius)
    return np.nonzero(np.isfinite(t0) & (t1 > t_min))[0]


def shade_surface(material, lights, ambient: float, albedo, normal, view_dir) -> np.ndarray:
    """Lambert + ambient + Blinn-Phong colour of surface points, clipped to [0, 1].

    Args:
        material: with ``specular`` (weight) and ``shininess`` (exponent).
        lights: sequence with ``direction`` (3,) unit towards the light and ``color`` (3,).
        ambient: ambient intensity (white). albedo: (M, 3). normal: (M, 3) unit.
        view_dir: (M, 3) unit vectors from the surface towards the eye.

    Returns:
        (M, 3) RGB.
    """
    facing = dot(normal, view_dir)[..., None]
    n = np.where(facing < 0.0, -normal, normal)  # open surfaces seen from behind
    col = ambient * albedo
    for light in lights:
        ndl = np.maximum(n @ light.direction, 0.0)[..., None]
        half = light.direction + view_dir
        half = half / np.maximum(np.sqrt(dot(half, half)), 1e-12)[..., None]
        ndh = np.maximum(dot(n, half), 0.0)[..., None]
        highlight = material.specular * ndh ** material.shininess * (ndl > 0.0)
        col = col + light.color * (albedo * ndl + highlight)
    return np.clip(col, 0.0, 1.0)


def shade(spec, hits: RayHits, directions) -> np.ndarray:
    """(R, 3) colour of traced rays; misses get ``spec.background`` (black when None).

    Args:
        spec: scene spec. hits: :func:`trace` output. directions: (R, 3) the rays' unit directions.
    """
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    bg = np.zeros(3) if spec.background is None else np.asarray(spec.background, dtype=np.float64)
    rgb = np.broadcast_to(bg, d.shape).copy()
    for i, mat in enumerate(spec.materials):
        sel = np.nonzero(hits.shape_id == i)[0]
        if sel.size == 0:
            continue
        albedo = sample_texture(mat.texture, hits.uv[sel])
        rgb[sel] = shade_surface(mat, spec.lights, spec.ambient, albedo, hits.normal[sel], -d[sel])
    return rgb


def subpixel_offsets(k: int) -> np.ndarray:
    """(k*k, 2) offsets (du, dv) in [0, 1) of a regular k x k grid of sub-pixel sample centres."""
    g = (np.arange(k) + 0.5) / k
    dv, du = np.meshgrid(g, g, indexing="ij")
    return np.stack([du.ravel(), dv.ravel()], axis=-1)


def render_view(spec, K, c2w, height: int, width: int, supersample: int = 2) -> dict:
    """Render one camera.

    Args:
        spec: scene spec. K: (3, 3). c2w: (4, 4) OpenCV camera-to-world.
        height, width: image size. supersample: k, RGB and alpha average k x k sub-pixel rays.

    Returns:
        dict of float64 arrays: rgb (H, W, 3) composited on the background, alpha (H, W)
        coverage, depth (H, W) ray distance, depth_z (H, W) camera z, normals (H, W, 3) world
        unit normals, and mask (H, W) bool; depth / normals / mask from the pixel-centre ray
        (0 where it misses).
    """
    k = int(supersample)
    if k < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    K, c2w = np.asarray(K, dtype=np.float64), np.asarray(c2w, dtype=np.float64)
    corner = cameras.pixel_centers(height, width) - 0.5
    uv_sub = corner[:, :, None, :] + subpixel_offsets(k)
    o, d = cameras.pixel_rays(K, c2w, uv_sub)
    hits = trace(spec, o, d)
    rgb = shade(spec, hits, d).reshape(height, width, k * k, 3).mean(axis=2)
    alpha = hits.hit.reshape(height, width, k * k).mean(axis=2)
    if k % 2 == 1:
        mid = (k // 2) * k + k // 2
        pick = lambda a: a.reshape((height, width, k * k) + a.shape[1:])[:, :, mid]
        t, normal, hit, dc = pick(hits.t), pick(hits.normal), pick(hits.hit), d[:, :, mid]
    else:
        oc, dc = cameras.pixel_rays(K, c2w, cameras.pixel_centers(height, width))
        ch = trace(spec, oc, dc)
        t, normal, hit = (a.reshape((height, width) + a.shape[1:]) for a in (ch.t, ch.normal, ch.hit))
    depth = np.where(hit, t, 0.0)
    depth_z = depth * (dc @ c2w[:3, 2])
    return dict(rgb=rgb, alpha=alpha, depth=depth, depth_z=depth_z, normals=np.where(hit[..., None], normal, 0.0),
                mask=hit)


def render_views(spec, K, c2w, height: int, width: int, supersample: int = 2) -> dict:
    """Render several cameras with :func:`render_view`.

    Args:
        spec: scene spec. K: (3, 3) shared or (N, 3, 3). c2w: (N, 4, 4) (or (4, 4) for one view).
        height, width: image size. supersample: sub-pixel grid size k.

    Returns:
        dict of the same keys as :func:`render_view`, each stacked to a leading (N,) axis.
    """
    c2w = np.asarray(c2w, dtype=np.float64)
    c2w = c2w[None] if c2w.ndim == 2 else c2w
    K = np.broadcast_to(np.asarray(K, dtype=np.float64), (c2w.shape[0], 3, 3))
    views = [render_view(spec, K[i], c2w[i], height, width, supersample) for i in range(c2w.shape[0])]
    return {key: np.stack([v[key] for v in views]) for key in views[0]}
