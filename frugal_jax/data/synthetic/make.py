"""The one entry point to the built-in procedural scenes: static, dynamic and transient."""

from __future__ import annotations

from ..scene import Scene
from .dynamic import make_dynamic_scene
from .scenes import check_args, make_static_scene
from .transient import make_transient_scene


def make_scene(name: str, *, width: int = 100, height: int = 100, views: int = 100, test_views: int | None = None,
               seed: int = 0, supersample: int = 2) -> Scene:
    """Render a built-in procedural scene exactly.

    Args:
        name: one of BUILTIN_SCENES.
        width, height: image size in pixels.
        views: "object", "dynamic": training views; "forward": views in total when ``test_views`` is None.
        test_views: "object": test views after the training ones (default 25). "forward": None holds
            out every 8th view (LLFF protocol); a number adds that many views and holds out evenly
            spaced ones. "dynamic": test frames after the training ones (default 20).
        seed: layout, texture and camera-jitter seed (the same seed gives identical scenes).
        supersample: k, RGB and alpha average k x k sub-pixel rays.

    Returns:
        A :class:`~frugal_jax.data.scene.Scene` (fmt "synthetic"; val_ids = test_ids) whose meta holds
        "depth_z" (N, H, W), "normals" (N, H, W, 3), "mesh" (trimesh.Trimesh), "seed" and "spec".
        "dynamic" returns :func:`.dynamic.make_dynamic_scene`'s scene instead (``times`` set; meta
        "moving_mask", "static_images", "spec_at", "seed", ...; no single GT mesh). "transient" returns
        :func:`.transient.make_transient_scene`'s lidar transients of the object scene (default 3 test
        views; ``supersample`` does not apply: its pixel filter averages 4 jittered rays).
    """
    check_args(name, width, height, views, test_views, supersample)
    if name == "dynamic":
        return make_dynamic_scene(width=width, height=height, views=views, test_views=test_views, seed=seed,
                                  supersample=supersample)
    if name == "transient":
        return make_transient_scene(width=width, height=height, views=views,
                                    test_views=3 if test_views is None else test_views, seed=seed)
    return make_static_scene(name, width=width, height=height, views=views, test_views=test_views, seed=seed,
                             supersample=supersample)
