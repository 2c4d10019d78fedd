"""Built-in scenes by name: rendered once into a cache folder in a real format, then loaded like user data."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from .load import load_scene
from .scene import Scene
from .synthetic import BUILTIN_SCENES, make_scene, write_scene

#: The on-disk format each built-in scene is stored in (the format its real counterpart uses).
NATIVE_FORMAT = {"object": "blender", "forward": "llff"}


def cache_root() -> Path:
    """Where built-in scenes are written: $FRUGAL_JAX_CACHE, else ~/.cache/frugal_jax/scenes."""
    return Path(os.environ.get("FRUGAL_JAX_CACHE", Path.home() / ".cache" / "frugal_jax")) / "scenes"


def builtin_scene_dir(name: str, *, fmt: str | None = None, width: int = 100, height: int = 100,
                      views: int | None = None, seed: int = 0) -> Path:
    """Render built-in scene ``name`` into the cache (once) and return its folder.

    The folder is written under a temporary name and renamed when complete, so an
    interrupted render never leaves a half-written scene behind.
    """
    if name not in BUILTIN_SCENES:
        raise ValueError(f"unknown built-in scene {name!r}; choose from {list(BUILTIN_SCENES)}")
    fmt = fmt or NATIVE_FORMAT[name]
    views = views or (100 if name == "object" else 24)
    folder = cache_root() / f"{name}-{fmt}-{width}x{height}-v{views}-s{seed}"
    if folder.is_dir():
        return folder
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
    try:
        write_scene(make_scene(name, width=width, height=height, views=views, seed=seed), fmt, tmp)
        os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def resolve_data(data: str, *, views: int | None = None, width: int = 100, height: int = 100,
                 seed: int = 0, **load_kwargs) -> Scene:
    """Load ``data``: a scene folder, or the name of a built-in scene (rendered into the cache first).

    Args:
        data: folder path or one of BUILTIN_SCENES.
        views: number of training views to keep (None: all).
        width, height, seed: built-in scene settings (ignored for folders).
        **load_kwargs: passed to :func:`load_scene`.
    """
    path = Path(data)
    if not path.exists() and data in BUILTIN_SCENES:
        path = builtin_scene_dir(data, width=width, height=height, seed=seed)
    return load_scene(path, views=views, **load_kwargs)
