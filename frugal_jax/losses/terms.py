"""Loss terms as pytrees and the objective that sums them.

A term is an ``eqx.Module`` with a ``weight`` and ``__call__(out, batch, params, key)``:

- ``out``: the renderer's output dict for the batch. Every method gives the standard keys
  ``rgb`` (B, 3), ``depth`` (B,), ``opacity`` (B,), ``weights`` (B, N) and ``t`` (B, N) of the
  training rays, plus its own (FrugalNeRF's per-scale outputs, the transient methods' ``transient``);
- ``batch``: the training batch, one row per ray of every per-ray array of the run's ray table
  (``run.rays``: ``origins``, ``directions``, ``rgb``, the arrays a user added, ...), plus the
  method's own entries;
- ``params``: the field being trained;
- ``key``: a PRNG key of the term's own (:func:`term_key`), new at every step.

It returns a scalar, or ``(scalar, logs)`` with a dict of scalar logs. An objective is a plain
``dict`` name -> term; a user adds a term by adding an entry. Weights are stored as arrays so
changing one never recompiles.
"""

from __future__ import annotations

import inspect
import zlib

import equinox as eqx
import jax
import jax.numpy as jnp


def as_weight(w) -> jax.Array:
    """A loss weight as a float32 array leaf (traced under jit, so schedules don't recompile)."""
    return jnp.asarray(w, dtype=jnp.float32)


class Photometric(eqx.Module):
    """Mean squared error between rendered and target colours."""

    weight: jax.Array = eqx.field(default_factory=lambda: as_weight(1.0), converter=as_weight)

    def __call__(self, out, batch, params, key=None):
        return jnp.mean(jnp.square(out["rgb"] - batch["rgb"]))


def term_key(key, name: str):
    """The PRNG key of the term called ``name``: ``key`` folded with a hash of the name, so a term's
    random numbers depend only on the step's key and its own name (adding a term changes no other's)."""
    return jax.random.fold_in(key, zlib.crc32(name.encode("utf-8")) & 0x7FFFFFFF)


class LossTermError(TypeError, ValueError):
    """A loss term that does not follow the protocol (a ValueError too, so the command line reports it
    in one line like any other bad input)."""


def check_term(name: str, term) -> None:
    """A clear error for a term that cannot be called as ``term(out, batch, params, key)``."""
    try:
        inspect.signature(term).bind(None, None, None, None)
    except TypeError:
        raise LossTermError(f"loss term {name!r} ({type(term).__name__}): __call__ must take (out, batch, params, "
                            "key) (see frugal_jax.losses.terms)") from None
    except ValueError:  # no signature to inspect (a builtin): let the call decide
        pass
    if not hasattr(term, "weight"):
        raise LossTermError(f"loss term {name!r} ({type(term).__name__}) has no weight")


def evaluate(terms: dict, out, batch, params, key=None):
    """Weighted total and the unweighted value of every term.

    Each term is called as ``term(out, batch, params, term_key(key, name))`` (``None`` for its key when
    ``key`` is None). A term may return ``(value, logs)`` instead of a value: its ``logs`` (a dict of
    scalars, e.g. an acceptance rate) are reported as ``"<name>_<key>"`` and do not enter the total.

    Returns:
        total (), values {name: (), and "<name>_<key>": () for the terms' logs}.
    """
    values, extra = {}, {}
    for name, term in terms.items():
        check_term(name, term)
        v = term(out, batch, params, None if key is None else term_key(key, name))
        if isinstance(v, tuple):
            v, logs = v
            extra.update({f"{name}_{k}": x for k, x in logs.items()})
        values[name] = v
    total = sum(terms[name].weight * v for name, v in values.items())
    return total, {**values, **extra}


def reweight(terms: dict, **weights) -> dict:
    """A copy of the objective with some weights replaced."""
    unknown = set(weights) - set(terms)
    if unknown:
        raise KeyError(f"no loss terms named {sorted(unknown)}; the objective has {sorted(terms)}")
    return {name: (eqx.tree_at(lambda t: t.weight, term, as_weight(weights[name])) if name in weights else term)
            for name, term in terms.items()}
