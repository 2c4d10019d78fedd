"""What a transient / surface run adds to its run directory: transient IoU, mesh.ply, Chamfer, plots."""

from __future__ import annotations

import numpy as np

from ..mesh.extract import extract_mesh
from ..mesh.visibility import points_seen
from ..metrics.geometry import chamfer_scores
from ..metrics.transient import transient_iou


def test_transients(run, views) -> tuple[list, list]:
    """Rendered and clean measured transients (H, W, T, C) of ``views``."""
    preds = [run.render_view(int(v))["transient"] for v in views]
    return preds, [run.clean_transients[int(v)] for v in views]


def plot_transients(path, pred, gt, bin_width: float, t0: float, n_pixels: int = 3) -> None:
    """Measured vs predicted transients (summed over channels) of the brightest pixels of one view."""
    from matplotlib.figure import Figure  # no pyplot: the caller's matplotlib backend is left alone

    g, p = gt.sum(axis=-1), pred.sum(axis=-1)
    flat = np.argsort(g.sum(axis=-1).reshape(-1))[::-1][:n_pixels]
    path_length = t0 + bin_width * np.arange(g.shape[-1])
    fig = Figure(figsize=(4 * len(flat), 3))
    axes = fig.subplots(1, len(flat), squeeze=False)
    for ax, f in zip(axes[0], flat):
        y, x = np.unravel_index(f, g.shape[:2])
        ax.plot(path_length, g[y, x], label="measured (clean)", color="k")
        ax.plot(path_length, p[y, x], label="predicted", color="tab:red", linestyle="--")
        ax.set_title(f"pixel ({y}, {x})")
        ax.set_xlabel("path length 2r (m)")
    axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def run_mesh(run):
    """The trained surface by marching cubes (SDF zero level, or the density threshold)."""
    cfg = run.cfg
    level = 0.0 if cfg.field == "sdf" else cfg.density_threshold
    return extract_mesh(run.mesh_function(), np.asarray(run.scene.bbox), cfg.mcubes_resolution, level=level,
                        kind="sdf" if cfg.field == "sdf" else "density")


def seen_by_training_cameras(scene, mesh):
    """Function of (P, 3) points on ``mesh`` (the GT) to (P,) bool: seen by a training camera,
    unoccluded and inside its image (:func:`..mesh.visibility.points_seen`)."""
    ids = np.asarray(scene.train_ids)
    height, width = scene.images.shape[1:3]
    return lambda points: points_seen(mesh, points, scene.intrinsics[ids], scene.c2w[ids], height, width)


def surface_outputs(run, rundir, views) -> dict:
    """Score the test transients, write ``mesh.ply`` and ``renders/transients.png``; metrics to add."""
    meta = run.scene.meta
    preds, gts = test_transients(run, views)
    ious = [float(transient_iou(p, g)) for p, g in zip(preds, gts)]
    if preds:
        plot_transients(rundir.file("renders", "transients.png"), preds[0], gts[0], float(meta["bin_width"]),
                        float(meta.get("t0", 0.0)))
    metrics = {"transient_iou": float(np.mean(ious)) if ious else None, "per_view_transient_iou": ious,
               "photons": run.cfg.photons}
    try:
        mesh = run_mesh(run)
    except ValueError as err:  # no crossing of the level: nothing to mesh yet
        return dict(metrics, chamfer=None, chamfer_squared=None, mesh_note=str(err))
    mesh.export(rundir.file("mesh.ply"))
    metrics.update(mesh_faces=int(len(mesh.faces)))
    gt = meta.get("mesh")
    scored = gt is not None and len(mesh.faces)
    if not scored:
        return dict(metrics, chamfer=None, chamfer_squared=None)
    # split by what the training cameras see: where they see nothing the score measures a guess
    return dict(metrics, **chamfer_scores(mesh, gt, seen_by_training_cameras(run.scene, gt)))
