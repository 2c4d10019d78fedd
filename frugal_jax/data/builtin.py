"""Built-in scenes by name: rendered once into a cache folder in a real format, then loaded like user data."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from .load import load_scene
from .scene import Scene
from .synthetic import BUILTIN_SCENES, make_dynamic_rig, make_scene, write_scene

#: The on-disk format each built-in scene is stored in (the format its real counterpart uses).
NATIVE_FORMAT = {"object": "blender", "forward": "llff", "dynamic": "dnerf", "transient": "transient"}
#: Views rendered when none are asked for (training views; "dynamic" in "dynerf": rig cameras).
DEFAULT_VIEWS = {"object": 100, "forward": 24, "dynamic": 50, "transient": 5}
DEFAULT_RIG_CAMERAS, DEFAULT_RIG_FRAMES = 6, 30


def cache_root() -> Path:
    """Where built-in scenes are written: $FRUGAL_JAX_CACHE, else ~/.cache/frugal_jax/scenes."""
    return Path(os.environ.get("FRUGAL_JAX_CACHE", Path.home() / ".cache" / "frugal_jax")) / "scenes"


def builtin_scene_dir(name: str, *, fmt: str | None = None, width: int = 100, height: int = 100,
                      views: int | None = None, seed: int = 0, frames: int | None = None) -> Path:
    """Render built-in scene ``name`` into the cache (once) and return its folder.

    The folder is written under a temporary name and renamed when complete, so an
    interrupted render never leaves a half-written scene behind. "dynamic" in format "dynerf" is
    rendered from a fixed rig (:func:`frugal_jax.data.synthetic.make_dynamic_rig`): ``views``
    cameras (default 6) x ``frames`` frames (default 30); every other case by :func:`make_scene`.
    """
    if name not in BUILTIN_SCENES:
        raise ValueError(f"unknown built-in scene {name!r}; choose from {list(BUILTIN_SCENES)}")
    fmt = fmt or NATIVE_FORMAT[name]
    rig = name == "dynamic" and fmt == "dynerf"
    if rig:
        views, frames = views or DEFAULT_RIG_CAMERAS, frames or DEFAULT_RIG_FRAMES
    else:
        views = views or DEFAULT_VIEWS[name]
    folder = cache_root() / (f"{name}-{fmt}-{width}x{height}-v{views}" + (f"-f{frames}" if rig else "") + f"-s{seed}")
    if folder.is_dir():
        return folder
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
    try:
        scene = (make_dynamic_rig(width=width, height=height, cameras=views, frames=frames, seed=seed) if rig
                 else make_scene(name, width=width, height=height, views=views, seed=seed))
        write_scene(scene, fmt, tmp)
        os.replace(tmp, folder)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        if not folder.is_dir():  # not another process that finished the same scene first
            raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def resolve_data(data: str, *, views: int | None = None, width: int = 100, height: int = 100,
                 seed: int = 0, **load_kwargs) -> Scene:
    """Load ``data``: a scene folder, or the name of a built-in scene (rendered into the cache first).

    Args:
        data: folder path or one of BUILTIN_SCENES (rendered in its NATIVE_FORMAT with its
            DEFAULT_VIEWS training views; ``views`` then picks among them).
        views: number of training views to keep (None: all).
        width, height, seed: built-in scene settings (ignored for folders).
        **load_kwargs: passed to :func:`load_scene`.
    """
    path = Path(data)
    if not path.exists() and data in BUILTIN_SCENES:
        path = builtin_scene_dir(data, width=width, height=height, seed=seed)
    return load_scene(path, views=views, **load_kwargs)
