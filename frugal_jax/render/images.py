"""Images from many rays, and the budgets a run renders with.

A view is rendered in fixed-size chunks of rays (one compiled program per chunk size and
settings); a chunk whose samples overflow the budgets is rendered again with doubled ones, so no
sample of an image is dropped. A training run sizes its budgets from a probe of its rays
(:func:`measure_budgets`) and raises one that overflowed (:func:`grown_budgets`).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .volume import RenderSettings, render_rays


@eqx.filter_jit
def _render_chunk(field, grid, origins, directions, settings, times=None):
    return render_rays(field, grid, origins, directions, jax.random.PRNGKey(0), settings, randomize=False,
                       times=times)


def render_image_rays(field, grid, origins, directions, settings: RenderSettings, chunk: int, times=None):
    """Render many rays in fixed-size chunks, growing a chunk's budgets until nothing overflows.

    ``times`` (M,) are the rays' capture times for a dynamic field (None for static fields).

    Returns:
        dict of rgb (M, 3), depth (M,), opacity (M,) as NumPy, and the evaluated sample counts.
    """
    m = origins.shape[0]
    pad = (-m) % chunk
    o = jnp.asarray(np.concatenate([origins, np.repeat(origins[-1:], pad, 0)]))
    d = jnp.asarray(np.concatenate([directions, np.repeat(directions[-1:], pad, 0)]))
    tt = None if times is None else jnp.asarray(np.concatenate([times, np.repeat(times[-1:], pad, 0)]), jnp.float32)
    parts = []
    for start in range(0, m + pad, chunk):
        s = settings
        while True:
            t_chunk = None if tt is None else tt[start:start + chunk]
            out = _render_chunk(field, grid, o[start:start + chunk], d[start:start + chunk], s, t_chunk)
            if int(out["density_overflow"]) == 0 and int(out["color_overflow"]) == 0:
                break
            s = dataclasses.replace(s, density_budget=min(2 * s.density_budget, s.n_samples),
                                    color_budget=min(2 * s.color_budget, s.n_samples))
        parts.append({k: np.asarray(out[k]) for k in ("rgb", "depth", "opacity", "ray_density_samples",
                                                       "ray_color_samples")})
    result = {k: np.concatenate([p[k] for p in parts])[:m] for k in parts[0]}
    # counted on the real rays only (the padding of the last chunk is not part of the image)
    result["density_evals"] = int(result.pop("ray_density_samples").sum())
    result["color_evals"] = int(result.pop("ray_color_samples").sum())
    return result


def as_images(out: dict, height: int, width: int) -> dict:
    """:func:`render_image_rays` output of a whole view reshaped to (H, W, ...) images, with its sample counts."""
    return {"rgb": out["rgb"].reshape(height, width, 3), "depth": out["depth"].reshape(height, width),
            "opacity": out["opacity"].reshape(height, width), "density_evals": out["density_evals"],
            "color_evals": out["color_evals"]}


def measure_budgets(field, grid, rays: dict, settings: RenderSettings, margin: float,
                    n_probe: int = 4096) -> tuple[float, float]:
    """(density, colour) budgets: ``margin`` x the occupied and shaded samples per ray on ``n_probe``
    training rays spread over the table (with their times when ``rays`` has them), at least 1."""
    full = dataclasses.replace(settings, density_budget=math.inf, color_budget=math.inf)
    idx = np.linspace(0, rays["rgb"].shape[0] - 1, n_probe).astype(np.int64)
    times = rays["times"][idx] if "times" in rays else None
    out = _render_chunk(field, grid, rays["origins"][idx], rays["directions"][idx], full, times)
    return (max(1.0, margin * int(out["density_evals"]) / n_probe),
            max(1.0, margin * int(out["color_evals"]) / n_probe))


def grown_budgets(logs: dict, batch_rays: int, margin: float, density_budget: float,
                  color_budget: float) -> tuple[float, float]:
    """Budgets after a step: one that overflowed becomes ``margin`` x what the step needed per ray."""
    if logs["density_overflow"] > 0:
        density_budget = margin * logs["occupied"] / batch_rays
    if logs["color_overflow"] > 0:
        color_budget = margin * (logs["color_evals"] + logs["color_overflow"]) / batch_rays
    return density_budget, color_budget


#: budget steps per doubling of :func:`on_ladder` (quarter octaves: at most 19 % above the need)
LADDER_STEPS = 4


def on_ladder(per_ray: float, n_rays: int, floor: float = 0.0) -> float:
    """A budget of at least ``per_ray`` evaluations per ray, raised so that a batch of ``n_rays`` gets
    a total on a fixed geometric ladder (2^(k/4) samples), and never below ``floor``.

    A budget is a static shape of the compiled step: keeping it on a ladder, and only ever raising
    it, bounds how many programs a run compiles (one per rung it climbs).
    """
    if math.isinf(per_ray):
        return per_ray
    total = max(1.0, per_ray * n_rays)
    rung = math.ceil(LADDER_STEPS * math.log2(total) - 1e-9)
    return max(floor, math.ceil(2.0 ** (rung / LADDER_STEPS)) / n_rays)


def finite_or_none(x: float):
    """JSON has no infinity: an unlimited budget is stored as None."""
    return None if math.isinf(x) else x
