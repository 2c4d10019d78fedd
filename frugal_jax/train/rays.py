"""Ray tables built from a Scene: every pixel of a set of views as (origin, direction, colour)."""

from __future__ import annotations

import numpy as np

from .. import cameras
from ..data.scene import Scene

NDC_NEAR = 1.0  # LLFF's NDC plane after bound scaling


def camera_rays(K, c2w, height: int, width: int, ndc: bool = False):
    """Rays of every pixel of a camera: origins, directions (H*W, 3) float32 (NDC if asked)."""
    o, d = cameras.pixel_rays(K, c2w, cameras.pixel_centers(height, width))
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    if ndc:
        o, d = cameras.ndc_rays(o, d, K[0, 0], K[1, 1], width, height, NDC_NEAR)
    return o.astype(np.float32), d.astype(np.float32)


def view_rays(scene: Scene, view: int):
    """Rays of one scene view (NDC for NDC scenes)."""
    return camera_rays(scene.intrinsics[view], scene.c2w[view], scene.height, scene.width, scene.ndc)


def ray_table(scene: Scene, views) -> dict:
    """All pixels of ``views``: dict of origins, directions, rgb (M, 3) float32 and view ids (M,)."""
    views = np.asarray(views)
    os, ds = zip(*(view_rays(scene, int(v)) for v in views))
    rgb = scene.images[views].reshape(-1, 3).astype(np.float32)
    ids = np.repeat(views, scene.height * scene.width)
    return {"origins": np.concatenate(os), "directions": np.concatenate(ds), "rgb": rgb, "view": ids}
