"""frugal_jax: few-view scene reconstruction in JAX.

Subpackages load on first use (``import frugal_jax`` itself imports neither JAX nor a mesh
library): ``cameras``, ``data``, ``fields``, ``render``, ``losses``, ``train``, ``methods``,
``metrics``, ``io``, ``math``, ``mesh``, ``wavelets`` (2-D DWT/IDWT), ``export`` (meshes of runs),
``runs`` (train / evaluate / render a run directory) and ``viz`` (pictures of model internals).
``Scene`` and ``load_scene`` are ``frugal_jax.data``'s.
"""

from __future__ import annotations

import importlib
import typing

__version__ = "0.1.0"

_SUBMODULES = ("cameras", "data", "export", "fields", "io", "losses", "math", "mesh", "methods", "metrics", "render",
               "runs", "train", "viz", "wavelets")
_FROM_DATA = ("Scene", "load_scene")

__all__ = [*_SUBMODULES, *_FROM_DATA, "__version__"]

if typing.TYPE_CHECKING:  # what static tools and IDEs see; at run time each loads on first access
    from . import (cameras, data, export, fields, io, losses, math, mesh, methods, metrics, render, runs, train,
                   viz, wavelets)
    from .data import Scene, load_scene


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    if name in _FROM_DATA:
        return getattr(importlib.import_module(f"{__name__}.data"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
