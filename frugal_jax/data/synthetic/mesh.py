"""Ground-truth triangle meshes of scene specs (world coordinates), for geometry metrics.

Vertices lie exactly on the analytic surfaces; faces are chords, so the mesh is
inside convex parts by at most the tessellation sag (about 1e-3 of a radius at
the default resolutions).
"""

from __future__ import annotations

import numpy as np
import trimesh

from .primitives import Box, Rectangle, Sphere, Torus


def _placed(vertices, faces, center, rotation) -> trimesh.Trimesh:
    """Mesh with local vertices (V, 3) moved to the world by x = R v + c."""
    return trimesh.Trimesh(vertices=vertices @ rotation.T + center, faces=faces, process=False)


def sphere_mesh(shape: Sphere, subdivisions: int = 4) -> trimesh.Trimesh:
    """Icosphere of ``subdivisions`` (>= 3) levels on the sphere."""
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = ico.vertices / np.linalg.norm(ico.vertices, axis=-1, keepdims=True) * shape.radius
    return _placed(v, ico.faces, shape.center, np.eye(3))


def box_mesh(shape: Box) -> trimesh.Trimesh:
    """The 12-triangle box, outward winding."""
    b = trimesh.creation.box(extents=2.0 * shape.half)
    return _placed(np.asarray(b.vertices), np.asarray(b.faces), shape.center, shape.rotation)


def rectangle_mesh(shape: Rectangle) -> trimesh.Trimesh:
    """Two triangles, wound so their normal is the rectangle's local +z."""
    hx, hy = shape.half
    v = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
    return _placed(v, np.array([[0, 1, 2], [0, 2, 3]]), shape.center, shape.rotation)


def torus_mesh(shape: Torus, major_sections: int = 128, minor_sections: int = 48) -> trimesh.Trimesh:
    """Parametric torus grid (closed, outward winding) with vertices on the surface."""
    th = np.arange(major_sections) * (2.0 * np.pi / major_sections)
    ph = np.arange(minor_sections) * (2.0 * np.pi / minor_sections)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = shape.major + shape.minor * np.cos(P)
    v = np.stack([ring * np.cos(T), ring * np.sin(T), shape.minor * np.sin(P)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(major_sections), np.arange(minor_sections), indexing="ij")
    i1, j1 = (i + 1) % major_sections, (j + 1) % minor_sections
    idx = lambda a, b: (a * minor_sections + b).ravel()
    a, b, c, d = idx(i, j), idx(i1, j), idx(i1, j1), idx(i, j1)
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)])
    return _placed(v, faces, shape.center, shape.rotation)


def primitive_mesh(shape) -> trimesh.Trimesh:
    """GT mesh of one primitive (infinite planes have none: ValueError)."""
    for kind, build in ((Sphere, sphere_mesh), (Box, box_mesh), (Rectangle, rectangle_mesh), (Torus, torus_mesh)):
        if isinstance(shape, kind):
            return build(shape)
    raise ValueError(f"no finite mesh for primitive {type(shape).__name__}")


def scene_mesh(spec) -> trimesh.Trimesh:
    """All primitives of ``spec`` concatenated into one world-space mesh (not boolean-merged)."""
    return trimesh.util.concatenate([primitive_mesh(s) for s in spec.shapes])
