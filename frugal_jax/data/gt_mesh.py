"""A scene's ground-truth mesh file (``gt_mesh.ply`` beside the images), as every writer saves it."""

from __future__ import annotations

from pathlib import Path

from ._checks import GT_MESH_NAME


def write_gt_mesh(scene, out_dir: Path) -> Path | None:
    """Save ``scene.meta["mesh"]`` (a trimesh, world frame of the scene) as ``out_dir/gt_mesh.ply``.

    Returns:
        the file written, or None when the scene has no GT mesh.
    """
    mesh = scene.meta.get("mesh") if isinstance(scene.meta, dict) else None
    if mesh is None:
        return None
    path = Path(out_dir) / GT_MESH_NAME
    mesh.export(path, file_type="ply")
    return path
