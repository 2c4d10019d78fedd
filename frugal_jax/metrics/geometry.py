"""Geometry metrics: surface sampling and the Chamfer distance.

Chamfer distance between point sets ``A`` and ``B``:
``0.5 * (mean_a min_b |a - b| + mean_b min_a |a - b|)`` (nearest neighbours by
a KD-tree). ``squared=True`` gives the form of Transientangelo's code, whose numbers its paper
reports: ``mean_a min_b |a - b|^2 + mean_b min_a |a - b|^2``, squared distances summed over the
two directions. Between meshes, both are sampled area-uniformly after scaling them
by one factor that makes the reference's largest bounding-box extent equal to
``ref_extent`` (Transientangelo's protocol, extent 10).

Two references put a score in context. :func:`resampling_floor` is the score of a perfect
reconstruction: two independent samplings of the same surface are not at distance 0 (for
``n`` points on area ``A`` the mean nearest distance is about ``0.5 sqrt(A / n)``).
:func:`chamfer_scores` also splits the reference-to-prediction direction by whether a
reference point is seen by a training camera: from a few views most of a surface
may be seen by none, and there the score measures a guess.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

__all__ = ["chamfer_distance", "chamfer_distance_points", "chamfer_distances", "chamfer_scores",
           "chamfer_scores_points", "directional_distances", "resampling_floor", "sample_surface"]


def _check_mesh(mesh, name: str) -> None:
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"{name} must be a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0 or not mesh.area > 0:
        raise ValueError(f"{name} has no surface to sample ({len(mesh.faces)} faces, area {mesh.area})")


def sample_surface(mesh: trimesh.Trimesh, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) float64 points drawn uniformly by area on the surface; the same seed gives the same points."""
    _check_mesh(mesh, "mesh")
    if int(n) != n or n < 1:
        raise ValueError(f"n must be an int >= 1, got {n!r}")
    points, _ = trimesh.sample.sample_surface(mesh, int(n), seed=np.random.default_rng(seed))
    return np.asarray(points, dtype=np.float64)


def _as_points(points, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"{name} must be a non-empty (N, 3) array, got shape {p.shape}")
    return p


#: cKDTree build settings: sliding-midpoint splits without shrinking nodes to their points. The same exact
#: distances as SciPy's defaults, 3x faster for 2 x 100 000 points where the two surfaces lie far apart (a
#: poor reconstruction: 2.2 s against 7.1 s), as fast where they are close.
KDTREE = {"balanced_tree": False, "compact_nodes": False, "leafsize": 32}


def _nearest(a, b) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each point of ``a`` to its nearest in ``b``, and from each of ``b`` to ``a``."""
    a, b = _as_points(a, "a"), _as_points(b, "b")
    return cKDTree(b, **KDTREE).query(a)[0], cKDTree(a, **KDTREE).query(b)[0]


def directional_distances(a, b, power: int = 1) -> tuple[float, float]:
    """Mean ``power`` of the distance from each point of ``a`` to its nearest in ``b``, and from ``b`` to ``a``."""
    return tuple(float(np.mean(d ** power)) for d in _nearest(a, b))


def _chamfer_forms(a_to_b, b_to_a) -> tuple[float, float]:
    """(mean of the two directional mean distances, sum of the two directional mean squared distances)."""
    return (0.5 * (float(a_to_b.mean()) + float(b_to_a.mean())),
            float(np.mean(a_to_b ** 2)) + float(np.mean(b_to_a ** 2)))


def chamfer_distance_points(a, b, squared: bool = False) -> float:
    """Chamfer distance between (N, 3) and (M, 3) point sets: the mean of the two directional mean
    distances, or with ``squared`` the sum of the two directional mean squared distances."""
    return _chamfer_forms(*_nearest(a, b))[int(squared)]


def reference_scale(ref_mesh: trimesh.Trimesh, ref_extent: float | None) -> float:
    """Factor that makes the reference's largest bbox extent ``ref_extent`` (1 for None)."""
    if ref_extent is None:
        return 1.0
    if not ref_extent > 0:
        raise ValueError(f"ref_extent must be > 0 or None, got {ref_extent!r}")
    largest = float(np.max(ref_mesh.extents))
    if not largest > 0:
        raise ValueError("the reference mesh has zero extent; cannot scale it to ref_extent")
    return float(ref_extent) / largest


def chamfer_distances(pred_mesh: trimesh.Trimesh, ref_mesh: trimesh.Trimesh, n_points: int = 100000,
                      seed: int = 0, ref_extent: float | None = 10.0) -> tuple[float, float]:
    """Both forms of :func:`chamfer_distance` (plain, squared) from one sampling of the two meshes."""
    scores = chamfer_scores(pred_mesh, ref_mesh, None, n_points, seed, ref_extent)
    return scores["chamfer"], scores["chamfer_squared"]


def chamfer_distance(pred_mesh: trimesh.Trimesh, ref_mesh: trimesh.Trimesh, n_points: int = 100000,
                     seed: int = 0, ref_extent: float | None = 10.0, squared: bool = False) -> float:
    """Chamfer distance between two meshes, in units where the reference's largest extent is ``ref_extent``.

    Both meshes are sampled with ``n_points`` points from the same ``seed``
    (so identical meshes give exactly 0) and scaled by the same factor. ``squared``: the paper's
    form (see the module docs).
    """
    return chamfer_distances(pred_mesh, ref_mesh, n_points, seed, ref_extent)[int(squared)]


def resampling_floor(ref_mesh: trimesh.Trimesh, n_points: int = 100000, ref_extent: float | None = 10.0,
                     seeds: tuple[int, int] = (0, 1)) -> tuple[float, float]:
    """Both forms of the Chamfer distance (plain, squared) between two independent samplings of
    ``ref_mesh``: what a reconstruction equal to the reference scores with ``n_points`` points."""
    scale = reference_scale(ref_mesh, ref_extent)
    a, b = (sample_surface(ref_mesh, n_points, seed) * scale for seed in seeds)
    return _chamfer_forms(*_nearest(a, b))


def chamfer_scores_points(pred, ref, ref_seen=None) -> dict:
    """:func:`chamfer_scores` of (N, 3) and (M, 3) point sets, from one pair of KD-tree queries;
    ``ref_seen``: None or (M,) bool, which points of ``ref`` are seen."""
    pred_to_ref, ref_to_pred = _nearest(pred, ref)
    plain, squared = _chamfer_forms(pred_to_ref, ref_to_pred)
    out = {"chamfer": plain, "chamfer_squared": squared}
    if ref_seen is None:
        return out
    is_seen = np.asarray(ref_seen, dtype=bool)
    if is_seen.shape != (len(ref_to_pred),):
        raise ValueError(f"seen must give one bool per point ({len(ref_to_pred)}), got shape {is_seen.shape}")

    def mean(mask):
        return float(ref_to_pred[mask].mean()) if mask.any() else None

    return dict(out, seen_fraction=float(is_seen.mean()), completeness_seen=mean(is_seen),
                completeness_unseen=mean(~is_seen))


def chamfer_scores(pred_mesh: trimesh.Trimesh, ref_mesh: trimesh.Trimesh, seen=None, n_points: int = 100000,
                   seed: int = 0, ref_extent: float | None = 10.0) -> dict:
    """Both forms of :func:`chamfer_distance` and, given ``seen``, the reference-to-prediction
    direction split by visibility, all from one sampling of the two meshes.

    Args:
        pred_mesh, ref_mesh: the meshes, sampled and scaled as by :func:`chamfer_distances`.
        seen: None, or a function of (P, 3) points on ``ref_mesh`` (its own coordinates) to (P,) bool,
            e.g. :func:`frugal_jax.mesh.visibility.points_seen` with the training cameras.

    Returns:
        dict with ``chamfer`` and ``chamfer_squared``; with ``seen`` also ``seen_fraction`` (share of
        the reference's points that are seen, an area share), ``completeness_seen`` and
        ``completeness_unseen`` (mean distance from the reference's seen / unseen points to the
        prediction's; None where there are no such points).
    """
    _check_mesh(pred_mesh, "pred_mesh")
    _check_mesh(ref_mesh, "ref_mesh")
    scale = reference_scale(ref_mesh, ref_extent)
    pred = sample_surface(pred_mesh, n_points, seed) * scale
    ref = sample_surface(ref_mesh, n_points, seed)
    return chamfer_scores_points(pred, ref * scale, None if seen is None else seen(ref))
