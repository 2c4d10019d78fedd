"""Methods: one module per method, each a config dataclass plus a run class built from it."""

from __future__ import annotations

from . import frugalnerf, kplanes, nerf2mesh, tensorf, transientangelo, waveplanes

#: name -> (config class, run class). Every run class follows the protocol of train/loop.py.
METHODS = {"tensorf": (tensorf.TensoRFConfig, tensorf.TensoRFRun),
           "frugalnerf": (frugalnerf.FrugalNeRFConfig, frugalnerf.FrugalNeRFRun),
           "waveplanes": (waveplanes.WavePlanesConfig, waveplanes.WavePlanesRun),
           "kplanes": (kplanes.KPlanesConfig, kplanes.KPlanesRun),
           "nerf2mesh": (nerf2mesh.Nerf2MeshConfig, nerf2mesh.Nerf2MeshRun),
           **transientangelo.SURFACE_METHODS}


def get_method(name: str):
    """(config class, run class) of a method, with a clear error for an unknown name."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; available: {sorted(METHODS)}") from None


__all__ = ["METHODS", "get_method", "frugalnerf", "kplanes", "nerf2mesh", "tensorf", "transientangelo", "waveplanes"]
