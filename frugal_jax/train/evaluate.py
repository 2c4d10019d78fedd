"""Test-view evaluation: renders, image and depth metrics, cost per pixel, outputs on disk."""

from __future__ import annotations

import numpy as np

from ..io import write_exr, write_png
from ..io.rundir import RunDir
from ..metrics import depth_l1, psnr, ssim


def evaluate_views(run, views) -> dict:
    """Render ``views`` and score them.

    Returns:
        dict with psnr, ssim, depth_l1 (None when the scene has no GT depth), samples_per_ray
        (density evaluations per ray), color_evals_per_ray, and the renders (list of dicts).
    """
    scene = run.scene
    renders, ps, ss, dl = [], [], [], []
    density_evals = color_evals = 0
    for v in views:
        out = run.render_view(int(v))
        gt = scene.images[v]
        ps.append(float(psnr(out["rgb"], gt)))
        ss.append(float(ssim(out["rgb"], gt)))
        if scene.depth is not None and not scene.ndc:
            mask = scene.depth[v] > 0
            if scene.masks is not None:
                mask &= scene.masks[v] > 0.5
            dl.append(float(depth_l1(out["depth"], scene.depth[v], mask)))
        density_evals += out["density_evals"]
        color_evals += out["color_evals"]
        renders.append(out)
    n_rays = max(len(views), 1) * scene.height * scene.width
    return {"psnr": float(np.mean(ps)), "ssim": float(np.mean(ss)),
            "depth_l1": float(np.mean(dl)) if dl else None,
            "per_view_psnr": ps, "samples_per_ray": density_evals / n_rays,
            "color_evals_per_ray": color_evals / n_rays, "renders": renders}


def write_renders(rundir: RunDir, views, renders, prefix: str = "test") -> None:
    """PNG colour and EXR depth of each render into ``renders/`` and ``depth/``."""
    for v, out in zip(views, renders):
        write_png(rundir.file("renders", f"{prefix}_{int(v):03d}.png"), np.clip(out["rgb"], 0, 1))
        write_exr(rundir.file("depth", f"{prefix}_{int(v):03d}.exr"), out["depth"].astype(np.float32))
