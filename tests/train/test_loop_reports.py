"""What the training loop reports besides the curve: a run stuck with nothing shaded, its compilations."""

import jax

from frugal_jax.train.loop import UNSHADED_STEPS, unshaded_warning


def test_unshaded_warning_only_for_a_run_that_never_shaded():
    message = unshaded_warning(UNSHADED_STEPS, 0.0)
    assert message is not None and "weight_threshold=0" in message and f"first {UNSHADED_STEPS} steps" in message
    assert unshaded_warning(UNSHADED_STEPS, 1.0) is None  # one shaded sample: the density has a gradient
    assert unshaded_warning(UNSHADED_STEPS - 1, 0.0) is None and unshaded_warning(UNSHADED_STEPS + 1, 0.0) is None


class _ShapeChangingRun:
    """A least-squares fit whose batch grows from 3 to 5 values at step 3: its step needs two programs."""

    name = "shapes"
    objective = {}

    def __init__(self):
        import jax.numpy as jnp
        import optax

        from frugal_jax.train.state import init_state, make_train_step

        def loss(params, key, target):
            residual = params["x"] - target
            return jnp.mean(residual ** 2), {"psnr": jnp.float32(0.0)}

        self.optimizer = optax.sgd(0.1)
        self.state = init_state({"x": jnp.float32(0.0)}, self.optimizer, jax.random.PRNGKey(0))
        self._step = make_train_step(loss, self.optimizer)

    @property
    def step(self) -> int:
        return int(self.state.step)

    def train_step(self) -> dict:
        import jax.numpy as jnp

        n = 3 if self.step < 3 else 5
        self.state, logs = self._step(self.state, jnp.arange(n, dtype=jnp.float32))
        return {k: float(v) for k, v in logs.items()} | {"density_overflow": 0.0, "color_overflow": 0.0}

    def checkpoint_tree(self):
        return {"state": self.state}

    def checkpoint_meta(self) -> dict:
        return {}

    def like_tree(self, meta: dict):
        return {"state": self.state}

    def restore(self, tree, meta: dict):
        self.state = tree["state"]


def test_fit_counts_the_step_programs_and_their_compile_time(tmp_path):
    from frugal_jax.io.rundir import RunDir
    from frugal_jax.train.loop import fit

    run = _ShapeChangingRun()
    info = fit(run, RunDir.create(tmp_path / "run", config={"method": "shapes"}), 6, eval_views=[], progress=False)
    assert info["train_programs"] == 2  # one per batch shape
    assert info["compiled_programs"] >= 2  # the step's and those of the eager helpers (the PRNG split ...)
    assert 0.0 < info["compile_seconds"] <= info["train_seconds"]



def test_a_resumed_fit_adds_its_programs_to_those_before_the_stop(tmp_path):
    import pytest

    from frugal_jax.io.rundir import RunDir
    from frugal_jax.train.loop import Interrupted, fit

    folder = tmp_path / "run"
    with pytest.raises(Interrupted):  # steps 1-4: batches of 3, then of 5 (two programs)
        fit(_ShapeChangingRun(), RunDir.create(folder, config={"method": "shapes"}), 6, eval_views=[],
            progress=False, stop_after=4)
    info = fit(_ShapeChangingRun(), RunDir.create(folder, resume=True, config={"method": "shapes"}), 6,
               eval_views=[], progress=False)
    assert info["train_programs"] == 3  # the new process compiles its (new) step once more
    assert 0.0 < info["compile_seconds"] <= info["train_seconds"]
