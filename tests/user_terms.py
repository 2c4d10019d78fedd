"""A user's own loss terms, one of each kind, as the tests plug them into every method.

(a) :class:`OpacityPrior` reads only the standard outputs (and checks their shapes);
(b) :class:`RayWeightedColour` reads per-ray arrays the user added to the ray table (:func:`user_rays`);
(c) :class:`RandomProbe` draws random numbers from its own key.

The CLI loads them as ``tests/user_terms.py:OpacityPrior``; Python tests get this module from the
``user_terms`` fixture (the tests are not a package).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from frugal_jax.losses import as_weight

PATH = Path(__file__).resolve()
STANDARD = ("rgb", "depth", "opacity", "weights", "t")


class OpacityPrior(eqx.Module):
    """(a) Pushes each ray's opacity towards 0 or 1; logs how far the weights' sum is from the opacity."""

    weight: jax.Array = eqx.field(converter=as_weight, default=1e-3)

    def __call__(self, out, batch, params, key):
        B = batch["origins"].shape[0]
        missing = [k for k in STANDARD if k not in out]
        if missing:
            raise KeyError(f"standard outputs missing: {missing}")
        N = out["weights"].shape[1]
        shapes = {k: out[k].shape for k in STANDARD}
        if shapes != {"rgb": (B, 3), "depth": (B,), "opacity": (B,), "weights": (B, N), "t": (B, N)}:
            raise ValueError(f"standard outputs of {B} rays have shapes {shapes}")
        o = out["opacity"]
        gap = jnp.max(jnp.abs(jnp.sum(out["weights"], axis=-1) - o))
        return jnp.mean(o * (1.0 - o)), {"weights_gap": gap}


class RayWeightedColour(eqx.Module):
    """(b) Squared colour error weighted per ray by the user's ``batch["ray_weight"]``; logs the largest
    difference between the user's copy of the origins and the batch's own (0 when rows line up)."""

    weight: jax.Array = eqx.field(converter=as_weight, default=0.1)

    def __call__(self, out, batch, params, key):
        err = jnp.sum(jnp.square(out["rgb"] - batch["rgb"]), axis=-1)
        misaligned = jnp.max(jnp.abs(batch["origins_copy"] - batch["origins"]))
        return jnp.mean(batch["ray_weight"] * err), {"misaligned": misaligned}


class RandomProbe(eqx.Module):
    """(c) The mean opacity of a few rays drawn with the term's key; logs one uniform draw of that key."""

    weight: jax.Array = eqx.field(converter=as_weight, default=1e-3)
    probes: int = eqx.field(static=True, default=4)

    def __call__(self, out, batch, params, key):
        k_idx, k_draw = jax.random.split(key)
        idx = jax.random.randint(k_idx, (self.probes,), 0, out["opacity"].shape[0])
        return jnp.mean(out["opacity"][idx]), {"draw": jax.random.uniform(k_draw)}


class OldStyleTerm(eqx.Module):
    """A term written for the old three-argument protocol (no key): refused when it is added."""

    weight: jax.Array = eqx.field(converter=as_weight)

    def __call__(self, out, batch, params):
        return jnp.mean(out["opacity"])


def terms() -> dict:
    return {"opacity_prior": OpacityPrior(), "colour": RayWeightedColour(), "probe": RandomProbe()}


def user_rays(table: dict) -> dict:
    """The per-ray arrays (b) reads, from the run's ray table."""
    n = table["origins"].shape[0]
    return {"ray_weight": np.linspace(0.5, 1.5, n, dtype=np.float32), "origins_copy": np.array(table["origins"])}


COLUMNS = ("opacity_prior", "colour", "probe", "opacity_prior_weights_gap", "colour_misaligned", "probe_draw")


def check_logs(logs: dict, objective: dict) -> None:
    """One step's logs: the terms' values and logs are there and right, and the loss is the weighted sum of
    every term of the objective the step evaluated."""
    for name in COLUMNS:
        assert math.isfinite(logs[name]), (name, logs[name])
    assert logs["colour_misaligned"] == 0.0
    assert logs["opacity_prior_weights_gap"] < 1e-4
    assert 0.0 < logs["probe_draw"] < 1.0
    total = sum(float(term.weight) * logs[name] for name, term in objective.items())
    assert abs(logs["loss"] - total) <= 1e-5 * abs(total) + 1e-9, (logs["loss"], total)


def check_curve(path: Path) -> list[dict]:
    """The terms' columns in ``curve.csv``, filled on every row; the key draws differ row to row."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert set(COLUMNS) <= set(rows[0]), sorted(rows[0])
    for row in rows:
        assert all(row[c] != "" for c in COLUMNS), row
        assert float(row["colour_misaligned"]) == 0.0
    draws = [float(r["probe_draw"]) for r in rows]
    assert len(set(draws)) == len(draws), draws
    return rows

