"""Unseen poses for few-view regularisers (RegNeRF): the cameras' focus point and cameras around it.

The focus point is the least-squares point nearest to every training camera's optical axis,
found with optimistix; unseen cameras sit on the sphere through the training cameras (radius:
their mean distance to the focus point), in the training cameras' band of elevations, and look at
the focus point.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import cameras


def _axis_residuals(p, args):
    centres, axes = args
    v = p[None, :] - centres
    return v - jnp.sum(v * axes, axis=-1, keepdims=True) * axes  # the part of p - c off each axis


def focus_point(c2w) -> np.ndarray:
    """(3,) point minimising the squared distances to the optical axes of cameras c2w (N, 4, 4), OpenCV."""
    c2w = np.asarray(c2w, np.float64)
    centres = jnp.asarray(c2w[:, :3, 3], jnp.float32)
    axes = jnp.asarray(c2w[:, :3, 2], jnp.float32)  # OpenCV: +z looks forward
    axes = axes / jnp.linalg.norm(axes, axis=-1, keepdims=True)
    start = jnp.mean(centres + axes, axis=0)
    sol = optx.least_squares(_axis_residuals, optx.LevenbergMarquardt(rtol=1e-7, atol=1e-7), start,
                             args=(centres, axes), max_steps=64, throw=False)
    p = np.asarray(sol.value, np.float64)
    if not np.all(np.isfinite(p)):  # parallel axes: no unique point
        p = np.asarray(start, np.float64)
    return p


def sphere_cameras(c2w, n: int, seed: int = 0) -> np.ndarray:
    """(n, 4, 4) random cameras on the training cameras' sphere around their focus point, looking at it."""
    c2w = np.asarray(c2w, np.float64)
    focus = focus_point(c2w)
    rel = c2w[:, :3, 3] - focus
    radius = float(np.mean(np.linalg.norm(rel, axis=-1)))
    elev = np.arcsin(np.clip(rel[:, 2] / np.linalg.norm(rel, axis=-1), -1.0, 1.0))
    rng = np.random.default_rng([seed, 23])
    s = rng.uniform(np.sin(elev.min()), np.sin(elev.max()), n) if n else np.zeros(0)
    az = rng.uniform(0.0, 2.0 * np.pi, n)
    c = np.sqrt(1.0 - s * s)
    eyes = focus + radius * np.stack([c * np.cos(az), c * np.sin(az), s], axis=-1)
    return np.stack([cameras.look_at(e, focus) for e in eyes]) if n else np.zeros((0, 4, 4))
