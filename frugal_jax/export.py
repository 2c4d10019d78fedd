"""Export any built run's field as a mesh: level set, clean-up, levels of detail (``frugal-jax export-mesh``
opens the run through :func:`frugal_jax.runs.export_mesh`).

The run's density (or SDF, for runs whose ``mesh_kind`` is "sdf") is meshed by
:func:`frugal_jax.mesh.pipeline.field_mesh` with its training cameras for culling; NDC fields
(forward-facing scenes) are moved back to the cameras' frame. Level k of detail keeps 4^-k of
the faces. Files go to ``<run>/mesh/``: ``mesh_lod{k}.{ply,obj,glb}`` and ``mesh.json`` with
face and vertex counts, each level's Chamfer distance to level 0 and, when the scene has a
ground-truth mesh, to it.
"""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from . import cameras
from .io.rundir import write_json
from .mesh import lod_chain, save_mesh
from .mesh.pipeline import MeshSettings, field_mesh
from .metrics.geometry import chamfer_distance
from .train.rays import NDC_NEAR

FORMATS = ("ply", "obj", "glb")


def run_field(run):
    """The field a run renders (WavePlanes: its decoded planes)."""
    return run.render_field() if hasattr(run, "render_field") else run.state.params


@eqx.filter_jit
def _density(field, x, t):
    return field.density(x) if t is None else field.density(x, jnp.full(x.shape[:1], t, x.dtype))


def density_fn(run, time: float | None = None):
    """(P, 3) -> (P,) density (or SDF) of a run's field; dynamic runs at ``time`` (default 0)."""
    if hasattr(run, "mesh_function"):  # runs that know their own iso-surface function (SDF runs)
        if time is not None:
            raise ValueError("--time is for dynamic runs (waveplanes, kplanes on a scene with times)")
        return run.mesh_function()
    field = run_field(run)
    t = (0.0 if time is None else float(time)) if getattr(run, "dynamic", False) else None
    if t is None and time is not None:
        raise ValueError("--time is for dynamic runs (waveplanes, kplanes on a scene with times)")
    return lambda x: _density(field, jnp.asarray(x, jnp.float32), t)


def ndc_to_world_fn(scene):
    """Vertices of an NDC field -> the cameras' frame (NDC of the first training camera's intrinsics)."""
    K = scene.intrinsics[scene.train_ids[0]]
    return lambda v: cameras.ndc_to_world(np.clip(v, -1.0, 0.999), K[0, 0], K[1, 1], scene.width, scene.height,
                                          NDC_NEAR)


def training_cameras(scene):
    ids = scene.train_ids
    return scene.intrinsics[ids], scene.c2w[ids], scene.height, scene.width


def parse_lods(text: str) -> tuple[int, ...]:
    """"0,1,2" -> (0, 1, 2); levels must be distinct non-negative integers including 0."""
    try:
        lods = tuple(sorted({int(v) for v in text.split(",") if v.strip()}))
    except ValueError:
        raise ValueError(f"--lod {text!r}: give comma-separated integers, e.g. 0,1,2") from None
    if not lods or lods[0] != 0:
        raise ValueError(f"--lod {text!r}: the levels must include 0 (the full mesh) and be >= 0")
    return lods


def mesh_settings(run, resolution: int | None = None, decimate_target: int | None = None,
                  level: float | None = None) -> MeshSettings:
    """The run's own mesh settings (NeRF2Mesh's config) or the defaults; unbounded/NDC scenes dilate 50 rings.

    The default density level is 10 (NeRF2Mesh's); NDC fields measure density per NDC length, so
    forward-facing runs usually want their own ``level``.
    """
    cfg = run.cfg
    kind = getattr(run, "mesh_kind", "density")
    if level is None and kind == "density":
        level = getattr(cfg, "density_threshold", None)
    return MeshSettings(resolution=resolution or getattr(cfg, "mcubes_resolution", 256), kind=kind, level=level,
                        rings=50 if run.scene.ndc else getattr(cfg, "visibility_rings", 5),
                        min_faces=getattr(cfg, "clean_min_faces", 8),
                        min_diameter=getattr(cfg, "clean_min_diameter", 0.05),
                        decimate_target=(getattr(cfg, "decimate_target", 300000) if decimate_target is None
                                         else decimate_target))


def export_run_mesh(run, out_dir: str | Path, formats=("ply",), lods=(0,), resolution: int | None = None,
                    time: float | None = None, decimate_target: int | None = None, level: float | None = None,
                    progress: bool = False) -> dict:
    """Mesh a built run's field into ``out_dir``; returns the content of ``mesh.json``."""
    for fmt in formats:
        if fmt not in FORMATS:
            raise ValueError(f"unknown mesh format {fmt!r}; use one of {FORMATS}")
    scene, out_dir = run.scene, Path(out_dir)
    settings = mesh_settings(run, resolution, decimate_target, level)
    to_world = ndc_to_world_fn(scene) if scene.ndc else None
    mesh, stats = field_mesh(density_fn(run, time), np.asarray(scene.bbox), settings, training_cameras(scene),
                             to_world, progress=progress)
    chain = lod_chain(mesh, fractions=tuple(4.0 ** -k for k in lods))
    gt = scene.meta.get("mesh") if isinstance(scene.meta, dict) else None
    out_dir.mkdir(parents=True, exist_ok=True)
    levels = []
    for k, level in zip(lods, chain):
        files = [str(save_mesh(level["mesh"], out_dir / f"mesh_lod{k}.{fmt}")) for fmt in formats]
        entry = {"lod": k, "faces": level["faces"], "vertices": level["vertices"],
                 "chamfer_to_lod0": level["chamfer_to_level0"], "files": files}
        if gt is not None:
            entry["chamfer_to_gt"] = chamfer_distance(level["mesh"], gt)
        levels.append(entry)
    report = {"settings": {k: getattr(settings, k) for k in settings.__dataclass_fields__}, **stats,
              "time": time, "levels": levels}
    write_json(out_dir / "mesh.json", report)
    return report
