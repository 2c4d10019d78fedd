"""Which faces of a mesh the training cameras see, and culling of the rest.

NeRF2Mesh removes faces no training ray reaches (they are unconstrained by the
images) after dilating the visible set by a few rings of neighbours (5 for
object scenes, 50 for unbounded ones) so that holes do not open along
silhouettes. Here the rays are cast by trimesh's ray intersector (Embree when
installed): first hit per ray; a face is visible if any ray hits it first.

Cameras follow :mod:`frugal_jax.cameras`: ``K`` (N, 3, 3), ``c2w`` (N, 4, 4)
OpenCV axes, pixel centres at +0.5.
"""

from __future__ import annotations

import numpy as np
import trimesh

from frugal_jax import cameras

__all__ = ["cull_invisible", "face_rings", "keep_faces", "points_seen", "subpixel_points", "visible_faces"]


def _check_mesh(mesh) -> None:
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")


def _as_cameras(intrinsics, c2w) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3, 3) intrinsics (one K is broadcast) and (N, 4, 4) poses."""
    c2w = cameras.to_homogeneous(np.asarray(c2w, dtype=np.float64))
    if c2w.ndim == 2:
        c2w = c2w[None]
    if c2w.ndim != 3 or c2w.shape[1:] != (4, 4):
        raise ValueError(f"c2w must have shape (N, 4, 4) or (N, 3, 4), got {np.shape(c2w)}")
    K = np.asarray(intrinsics, dtype=np.float64)
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (len(c2w), 3, 3))
    if K.shape != (len(c2w), 3, 3):
        raise ValueError(f"intrinsics must have shape (3, 3) or ({len(c2w)}, 3, 3), got {K.shape}")
    return K, c2w


def subpixel_points(height: int, width: int, supersample: int = 1) -> np.ndarray:
    """(H * s * W * s, 2) image points: the centres of an s x s grid of cells in every pixel.

    ``s = 1`` gives the pixel centres ``(col + 0.5, row + 0.5)``.
    """
    h, w, s = int(height), int(width), int(supersample)
    if h < 1 or w < 1 or s < 1:
        raise ValueError(f"height, width and supersample must be >= 1, got {height}, {width}, {supersample}")
    return (cameras.pixel_centers(h * s, w * s) / s).reshape(-1, 2)


def visible_faces(mesh: trimesh.Trimesh, intrinsics, c2w, height: int, width: int, supersample: int = 1,
                  batch_rays: int = 1 << 20) -> np.ndarray:
    """Faces hit first by at least one camera ray.

    Parameters
    ----------
    mesh : the mesh.
    intrinsics : (N, 3, 3) or one (3, 3) K.
    c2w : (N, 4, 4) camera-to-world poses.
    height, width : image size in pixels.
    supersample : rays per pixel along each axis (s x s rays per pixel).
    batch_rays : rays traced per call, bounding memory.

    Returns
    -------
    (F,) bool.
    """
    _check_mesh(mesh)
    K, poses = _as_cameras(intrinsics, c2w)
    if int(batch_rays) < 1:
        raise ValueError(f"batch_rays must be >= 1, got {batch_rays}")
    uv = subpixel_points(height, width, supersample)
    visible = np.zeros(len(mesh.faces), dtype=bool)
    if len(mesh.faces) == 0:
        return visible
    intersector = mesh.ray
    for k, pose in zip(K, poses):
        for start in range(0, len(uv), int(batch_rays)):
            origins, dirs = cameras.pixel_rays(k, pose, uv[start : start + int(batch_rays)])
            hit = intersector.intersects_first(np.ascontiguousarray(origins), dirs)
            visible[hit[hit >= 0]] = True
    return visible


def points_seen(mesh: trimesh.Trimesh, points, intrinsics, c2w, height: int, width: int,
                tolerance: float = 1e-4) -> np.ndarray:
    """(P,) bool: points on ``mesh`` that some camera sees, unoccluded and inside its image.

    A point is seen by a camera when it projects inside the ``height`` x ``width`` image in front
    of it and the first hit of the ray from the camera's centre towards it is the point itself, not
    nearer than its distance minus ``tolerance`` (scene units). Unlike :func:`visible_faces` this
    does not depend on the size of the faces or on a ray count.
    """
    _check_mesh(mesh)
    K, poses = _as_cameras(intrinsics, c2w)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (P, 3), got {points.shape}")
    seen = np.zeros(len(points), dtype=bool)
    for k, pose in zip(K, poses):
        uv, z = cameras.project(points, k, pose)
        inside = (z > 0) & np.all(uv >= 0, axis=-1) & (uv[:, 0] < width) & (uv[:, 1] < height)
        idx = np.nonzero(inside & ~seen)[0]
        if not len(idx):
            continue
        offset = points[idx] - pose[:3, 3]
        distance = np.linalg.norm(offset, axis=-1)
        origins = np.broadcast_to(pose[:3, 3], offset.shape)
        locations, ray, _ = mesh.ray.intersects_location(np.ascontiguousarray(origins), offset / distance[:, None],
                                                         multiple_hits=False)
        first = np.full(len(idx), np.inf)
        first[ray] = np.linalg.norm(locations - origins[ray], axis=-1)
        seen[idx] = first >= distance - tolerance
    return seen


def face_rings(mesh: trimesh.Trimesh, selected, rings: int) -> np.ndarray:
    """Grow a face selection by ``rings`` steps of edge adjacency.

    One step adds every face that shares an edge with a selected face
    (``mesh.face_adjacency``: edges shared by exactly two faces, so faces meeting
    only at a vertex or across a non-manifold edge are not neighbours).
    ``rings=0`` returns a copy of the input.

    Returns
    -------
    (F,) bool.
    """
    _check_mesh(mesh)
    sel = np.asarray(selected)
    if sel.shape != (len(mesh.faces),) or sel.dtype != bool:
        raise ValueError(f"selected must be a bool array of shape ({len(mesh.faces)},), "
                         f"got {sel.dtype} {sel.shape}")
    if int(rings) != rings or rings < 0:
        raise ValueError(f"rings must be an int >= 0, got {rings!r}")
    sel = sel.copy()
    pairs = mesh.face_adjacency
    if len(pairs) == 0:
        return sel
    a, b = pairs[:, 0], pairs[:, 1]
    for _ in range(int(rings)):
        grown = sel.copy()
        grown[b[sel[a]]] = True
        grown[a[sel[b]]] = True
        if np.array_equal(grown, sel):
            break
        sel = grown
    return sel


def keep_faces(mesh: trimesh.Trimesh, keep) -> trimesh.Trimesh:
    """A new mesh with the faces where ``keep`` is true and only the vertices they use."""
    keep = np.asarray(keep, dtype=bool)
    faces = mesh.faces[keep]
    used, inverse = np.unique(faces.reshape(-1), return_inverse=True)
    return trimesh.Trimesh(vertices=mesh.vertices[used], faces=inverse.reshape(-1, 3), process=False)


def cull_invisible(mesh: trimesh.Trimesh, intrinsics, c2w, height: int, width: int, rings: int = 5,
                   supersample: int = 1) -> trimesh.Trimesh:
    """Keep the faces the cameras see, dilated by ``rings`` rings; drop unreferenced vertices.

    NeRF2Mesh uses ``rings=5`` for object scenes and ``rings=50`` for unbounded
    ones. Raises ValueError when no face is visible (usually a pose convention
    mismatch: cameras here look along +z, OpenCV axes).
    """
    visible = visible_faces(mesh, intrinsics, c2w, height, width, supersample=supersample)
    if not visible.any():
        n_cameras = len(_as_cameras(intrinsics, c2w)[1])
        raise ValueError(f"cull_invisible: no face of the mesh is hit by any ray of the {n_cameras} "
                         "cameras; check the poses (OpenCV axes, camera looks along +z) and intrinsics")
    return keep_faces(mesh, face_rings(mesh, visible, rings))
