"""CompileLog counts the programs XLA builds, one per set of shapes, and only while it is entered."""

import math

import jax
import jax.numpy as jnp
import numpy as np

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


def _train(data, steps=24, **overrides):
    from frugal_jax.data.builtin import resolve_data
    from frugal_jax.methods.tensorf import TensoRFConfig, TensoRFRun
    scene = resolve_data(data, views=4, width=20, height=16, seed=0)
    cfg = TensoRFConfig.for_scene(scene, steps, preset="fast", batch_rays=256, ndc_samples=24,
                                  upsample_steps=(3, 6, 9), alpha_mask_steps=(8, 16), alpha_mask_threshold=0.0,
                                  **overrides)
    run = TensoRFRun(cfg, scene)
    log = CompileLog()
    with log:
        while run.step < steps:
            run.train_step()
    return run, log.programs("train_step")


def test_tensorf_grows_its_grid_and_masks_inside_one_program():
    """Three upsamplings and two alpha masks on a forward-facing scene: one compiled step (the grid grows
    in place, the mask is a padded grid), the grid ends at its capacity."""
    run, programs = _train("forward", min_skip=1.0)  # budgets never pay here: the step never changes
    assert programs == 1
    field = run.state.params
    np.testing.assert_array_equal(field.resolution, field.capacity)
    assert run.masked and math.isinf(run.density_budget)


def test_budgets_and_a_bounded_box_cost_one_program_more():
    run, programs = _train("forward", min_skip=0.0)  # budgets adopted at the first mask
    assert programs <= 3 and not math.isinf(run.color_budget)  # one more, one more per rung climbed
    # a bounded scene: at the first mask the box shrinks (a new allocation) and the samples per ray
    # become the final grid's; the upsamplings before and after it change nothing
    run, programs = _train("object", min_skip=1.0)
    assert programs == 2
