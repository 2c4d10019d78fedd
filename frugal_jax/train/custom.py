"""What a user plugs into any run: loss terms and per-ray arrays.

Every run has ``objective`` (a dict name -> term, see :mod:`frugal_jax.losses.terms`), ``rays``
(the training ray table: a dict of arrays with one row per training ray, in the order of
:func:`frugal_jax.train.rays.ray_table`, view by view and row by row) and ``mesh`` (the devices
the rays are placed on). A step samples rows of every array of ``rays`` into its batch, so a
term reads an array a user added as ``batch[name]``.
"""

from __future__ import annotations

from typing import Callable, Mapping

import jax.numpy as jnp
import numpy as np

from ..losses.terms import check_term
from .sharding import on_mesh


def add_terms(run, terms: Mapping) -> None:
    """Add loss terms to ``run``'s objective (a name already in it is refused: reweight it instead)."""
    clash = sorted(set(terms) & set(run.objective))
    if clash:
        raise ValueError(f"the {run.name} objective already has terms named {clash}; choose other names "
                         f"(its terms: {sorted(run.objective)})")
    for name, term in terms.items():
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"loss term name {name!r} must be an identifier (it names a curve.csv column)")
        check_term(name, term)  # refused here, before a run directory is made, not in the first step
    run.objective = {**run.objective, **terms}


def add_rays(run, arrays: Mapping | Callable) -> None:
    """Add per-ray arrays to ``run.rays``.

    Args:
        arrays: a dict name -> array with one row per training ray (leading length ``len(run.rays
            ["origins"])``), or a function of the ray table (a dict of NumPy arrays) returning one.
    """
    if callable(arrays):
        arrays = arrays({k: np.asarray(v) for k, v in run.rays.items()})
    n = run.rays["origins"].shape[0]
    clash = sorted(set(arrays) & set(run.rays))
    if clash:
        raise ValueError(f"the ray table already has arrays named {clash}; its arrays: {sorted(run.rays)}")
    added = {}
    for name, value in arrays.items():
        value = np.asarray(value)
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"per-ray array name {name!r} must be an identifier")
        if value.ndim == 0 or value.shape[0] != n:
            raise ValueError(f"per-ray array {name!r} has shape {value.shape}; it needs one row per training "
                             f"ray ({n} rows: {len(run.scene.train_ids)} views x {run.scene.height} x "
                             f"{run.scene.width} pixels)")
        if value.dtype == np.float64:
            value = value.astype(np.float32)
        added[name] = jnp.asarray(value)
    run.rays = on_mesh({**run.rays, **added}, run.mesh)
