"""CompileLog counts the programs XLA builds, one per set of shapes, and only while it is entered."""

import jax
import jax.numpy as jnp

from frugal_jax.train.compiles import CompileLog


def _fresh_function():
    def cubic_plus_one(x):  # a new function object: nothing cached for it yet
        return x ** 3 + 1.0
    return jax.jit(cubic_plus_one)


def test_one_program_per_shape():
    f = _fresh_function()
    log = CompileLog()
    with log:
        f(jnp.ones(3))
        f(jnp.zeros(3))      # same shape: reuses the program
        f(jnp.ones((2, 2)))  # new shape: a second program
    assert log.programs("cubic_plus_one") == 2
    assert log.programs() >= 2
    assert log.seconds > 0.0
    traced = [e for e in log.events if e[0].endswith("jaxpr_trace_duration") and e[1] == "cubic_plus_one"]
    assert len(traced) == 2


def test_nothing_recorded_outside():
    f = _fresh_function()
    log = CompileLog()
    f(jnp.ones(4))
    with log:
        f(jnp.ones(4))  # compiled before the log was entered
    f(jnp.ones(5))      # compiled after it was left
    assert log.programs("cubic_plus_one") == 0
    with log:  # entered again, it goes on counting
        f(jnp.ones(6))
    assert log.programs("cubic_plus_one") == 1
