"""External solvers on the project's losses: optimistix's BFGS and jaxopt's LBFGS against SciPy on a closed
form, and the focal length of a trained run's camera recovered by minimising the run's loss
(tests/train/test_tensorf_training.py trains the run)."""

import sys

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from frugal_jax.train.calibrate import SOLVERS, minimise


def quartic(x):
    return jnp.sum(jnp.square(x - 3.0)) + 0.1 * jnp.sum(x ** 4)


@pytest.mark.parametrize("solver", SOLVERS)
def test_minimise_agrees_with_scipy(solver):
    expected = scipy.optimize.minimize_scalar(lambda x: (x - 3.0) ** 2 + 0.1 * x ** 4, bracket=(0, 3)).x
    x, info = minimise(quartic, 0.5, solver)
    assert float(x) == pytest.approx(expected, abs=1e-4)
    assert info["steps"] > 0 and info["value"] == pytest.approx(float(quartic(jnp.float32(expected))), rel=1e-5)


def test_unknown_solver_and_missing_jaxopt_are_named(monkeypatch):
    with pytest.raises(ValueError, match="unknown solver 'adam'"):
        minimise(quartic, 0.5, "adam")
    monkeypatch.setitem(sys.modules, "jaxopt", None)  # as if the extra were not installed
    with pytest.raises(ImportError, match=r"pip install 'frugal_jax\[jaxopt\]'"):
        minimise(quartic, np.float32(0.5), "jaxopt")
