"""The training state pytree and the jitted step builder."""

from __future__ import annotations

from typing import Any, Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import optax


class TrainState(eqx.Module):
    """Everything a step changes: parameters, optimiser state, step count and PRNG key."""

    params: Any
    opt_state: Any
    step: jax.Array
    key: jax.Array


def init_state(params, optimizer: optax.GradientTransformation, key, step: int = 0) -> TrainState:
    """A fresh TrainState (optimiser initialised on the array leaves of params)."""
    opt_state = optimizer.init(eqx.filter(params, eqx.is_inexact_array))
    return TrainState(params, opt_state, jnp.asarray(step, jnp.int32), key)


#: the name a training step's programs are compiled under (:class:`frugal_jax.train.compiles.CompileLog`)
STEP_NAME = "train_step"


def make_train_step(loss_fn: Callable, optimizer: optax.GradientTransformation):
    """Build a jitted step ``step(state, *args) -> (state, aux)``.

    Args:
        loss_fn: ``loss_fn(params, key, *args) -> (total, aux)``; ``aux`` is a dict of logs.
        optimizer: an optax transformation.

    Returns:
        The step function, jitted with ``eqx.filter_jit`` (non-array arguments are static); its
        programs are compiled under the name :data:`STEP_NAME`.
    """

    @eqx.filter_jit
    def train_step(state: TrainState, *args):
        key, sub = jax.random.split(state.key)
        (total, aux), grads = eqx.filter_value_and_grad(loss_fn, has_aux=True)(state.params, sub, *args)
        updates, opt_state = optimizer.update(grads, state.opt_state, eqx.filter(state.params, eqx.is_inexact_array))
        params = eqx.apply_updates(state.params, updates)
        aux = dict(aux, loss=total)
        return TrainState(params, opt_state, state.step + 1, key), aux

    return train_step
