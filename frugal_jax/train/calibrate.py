"""A trained run's loss as a function of physical parameters, minimised by an external solver.

The field stays fixed; what varies is a camera parameter (here the focal length of one view, as a
log scale of its intrinsics' ``fx, fy``). :func:`focal_loss` builds ``log_scale -> loss`` from the
run's renderer (``run.ray_renderer()``) and objective, and :func:`minimise` hands it to optimistix
(BFGS, a dependency) or to jaxopt's LBFGS (``pip install frugal_jax[jaxopt]``; jaxopt is no longer
maintained upstream, so it is an optional extra).
"""

from __future__ import annotations

import warnings
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import cameras
from ..losses import evaluate
from .rays import NDC_NEAR

SOLVERS = ("optimistix", "jaxopt")


def focal_loss(run, view: int, target=None, terms: dict | None = None) -> Callable:
    """``log_scale -> loss`` of ``run`` on the pixels of ``view`` with its focal lengths scaled by
    ``exp(log_scale)`` about the principal point.

    Args:
        run: a trained run (any method with ``ray_renderer()``: the volume and plane methods, the
            surface methods).
        view: the scene view whose camera is refitted.
        target: (H, W, 3) image to match (default: the view's image).
        terms: loss terms to evaluate (default: the run's objective at its current step); they see
            ``batch = {"rgb", "origins", "directions"}`` of the view's pixels.
    """
    scene = run.scene
    H, W = scene.height, scene.width
    target = scene.images[view] if target is None else target
    K0 = jnp.asarray(scene.intrinsics[view], jnp.float32)
    c2w = jnp.asarray(scene.c2w[view], jnp.float32)
    uv = jnp.asarray(cameras.pixel_centers(H, W).reshape(-1, 2), jnp.float32)
    rgb = jnp.asarray(np.asarray(target, np.float32).reshape(-1, 3))
    terms = run.step_objective() if terms is None else terms
    render, params = run.ray_renderer(), run.state.params

    def loss(log_scale):
        s = jnp.exp(log_scale)
        K = K0.at[0, 0].multiply(s).at[1, 1].multiply(s)
        o, d = cameras.pixel_rays(K, c2w, uv)
        if scene.ndc:
            o, d = cameras.ndc_rays(o, d, K[0, 0], K[1, 1], W, H, NDC_NEAR)
        out = render(params, o, d)
        total, _ = evaluate(terms, out, {"rgb": rgb, "origins": o, "directions": d}, params,
                            jax.random.PRNGKey(0))
        return total

    return loss


def minimise(fn: Callable, x0, solver: str = "optimistix", rtol: float = 1e-6, atol: float = 1e-8,
             max_steps: int = 100) -> tuple[jax.Array, dict]:
    """Minimise the scalar function ``fn`` from ``x0`` with optimistix's BFGS or jaxopt's LBFGS.

    Both solvers see ``fn / |fn(x0)|``: a photometric loss near its minimum is ~1e-5, and in float32
    BFGS's curvature updates vanish at that scale (it crawled 100 steps without converging); the
    minimiser is the same.

    Returns:
        (the minimiser, {"steps": iterations taken, "value": fn at the minimiser}).
    """
    x0 = jnp.asarray(x0, jnp.float32)
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; use one of {SOLVERS}")
    scale = float(jnp.abs(fn(x0)))
    scale = scale if np.isfinite(scale) and scale > 0 else 1.0
    raw, fn = fn, (lambda y: raw(y) / scale)
    if solver == "optimistix":
        sol = optx.minimise(lambda y, _: fn(y), optx.BFGS(rtol=rtol, atol=atol), x0, max_steps=max_steps,
                            throw=False)
        x, steps = sol.value, int(sol.stats["num_steps"])
    else:
        try:
            with warnings.catch_warnings():  # jaxopt warns on import that it is no longer maintained
                warnings.simplefilter("ignore", DeprecationWarning)
                import jaxopt
        except ImportError:
            raise ImportError("solver='jaxopt' needs the optional extra: pip install 'frugal_jax[jaxopt]'") from None
        # LBFGS.run compiles the whole loop (its zoom line search inlines the render several times: a
        # minute on the CPU), and with jit=False it runs the line search with jit disabled, one op at a
        # time; one compiled update step driven from Python takes seconds
        lbfgs = jaxopt.LBFGS(fun=jax.value_and_grad(fn), value_and_grad=True, tol=atol + rtol, maxiter=max_steps)
        update, x = jax.jit(lbfgs.update), x0
        state = lbfgs.init_state(x0)
        while int(state.iter_num) < max_steps and float(state.error) > lbfgs.tol:
            x_new, state = update(x, state)
            moved = float(jnp.max(jnp.abs(x_new - x) - rtol * jnp.abs(x_new)))
            x = x_new
            if moved <= atol:  # at float32's floor the gradient's noise stays above tol; x no longer moves
                break
        steps = int(state.iter_num)
    return x, {"steps": steps, "value": float(raw(x))}
