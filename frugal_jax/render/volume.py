"""The volume renderer: sample, skip empty space, compact, evaluate the field, composite.

Per-ray functions (sampling, compositing) are vmapped over rays; the field is
evaluated once on the flat set of compacted samples. Any field with
``density(x) -> (P,)`` and ``rgb(x, d) -> (P, 3)`` renders; a field whose density and colour
share features (K-Planes, WavePlanes) may offer ``density_and_features(x) -> ((P,), (P, D))``
and ``rgb_from_features(features, d)`` instead, so its features are looked up once.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from ..math import safe_norm, safe_normalize
from .compositing import alpha_weights, composite
from .occupancy import compact, evaluate_compacted
from .sampling import march_box, ray_jitter, stratified


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """Static settings of the renderer (hashable: a change recompiles).

    Attributes:
        n_samples: samples per ray.
        near, far: ray-parameter bounds.
        sampling: "box" (fixed steps from box entry, TensoRF) or "stratified" (bins in [near, far], NDC).
        step: distance between samples for "box".
        step_ratio: if set, "box" samples every ``step_ratio`` x ``field.voxel_size()`` instead (a traced
            step: a field whose grid grows inside a compiled step keeps one program); ``n_samples`` must
            then cover the smallest voxel the run will have.
        density_budget: mean density evaluations per ray kept after empty-space skipping
            (the static budget is ceil(rays * density_budget)); >= n_samples disables truncation.
        color_budget: same for colour evaluations, taken on samples whose weight exceeds weight_threshold.
        weight_threshold: colour is evaluated only where the compositing weight exceeds it.
        background: (3,) colour behind rays, or None (black).
    """

    n_samples: int
    near: float
    far: float
    sampling: str = "box"
    step: float = 0.01
    step_ratio: float | None = None
    density_budget: float = math.inf
    color_budget: float = math.inf
    weight_threshold: float = 1e-4
    background: tuple | None = (1.0, 1.0, 1.0)

    def budget(self, per_ray: float, n_rays: int) -> int:
        """Static budget for n_rays rays (never more than the samples there are)."""
        if per_ray >= self.n_samples:
            return n_rays * self.n_samples
        return int(math.ceil(n_rays * per_ray))


def sample_rays(origins, directions, aabb, settings: RenderSettings, key, randomize: bool, step=None):
    """Sample distances t (B, N), world-step deltas (B, N) and validity (B, N) for rays (B, 3); ``step``
    (possibly traced) replaces ``settings.step`` for "box" sampling."""
    B, N = origins.shape[0], settings.n_samples
    if settings.sampling == "box":
        u = ray_jitter(key, B, N, randomize, per_sample=False)
        t, deltas, valid = jax.vmap(march_box, in_axes=(0, 0, None, None, None, None, None, 0))(
            origins, directions, aabb, settings.near, settings.far, N, settings.step if step is None else step, u)
    elif settings.sampling == "stratified":
        u = ray_jitter(key, B, N, randomize, per_sample=True)
        t, deltas = jax.vmap(stratified, in_axes=(None, None, None, 0))(settings.near, settings.far, N, u)
        valid = jnp.ones_like(t, dtype=bool)
    else:
        raise ValueError(f"unknown sampling {settings.sampling!r}; use 'box' or 'stratified'")
    deltas = deltas * safe_norm(directions, axis=-1, keepdims=True)
    return t, deltas, valid


def render_rays(field, occupancy, origins, directions, key, settings: RenderSettings, randomize: bool = False,
                times=None):
    """Render a batch of rays.

    Args:
        field: a field with ``density`` and ``rgb`` and an ``aabb`` (2, 3); with ``times`` it is
            called as ``density(x, t)`` and ``rgb(x, d, t)`` (t: (P,) per sample).
        occupancy: an OccupancyGrid, or None to evaluate every sample in the box.
        origins, directions: (B, 3) rays (directions unit, or NDC directions).
        key: PRNG key for the sample jitter. settings: RenderSettings. randomize: jitter samples.
        times: optional (B,) capture time of each ray, in [0, 1] (dynamic fields).

    Returns:
        dict with rgb (B, 3), depth (B,), opacity (B,), weights (B, N), t (B, N), sigma (B, N), the
        per-ray sample counts ray_density_samples and ray_color_samples (B,) (before any
        budget truncation), and statistics: density_evals, color_evals (evaluated counts), density_overflow,
        color_overflow (samples that did not fit the budgets), occupied (samples
        passing empty-space skipping).
    """
    B, N = origins.shape[0], settings.n_samples
    step = None if settings.step_ratio is None else settings.step_ratio * field.voxel_size()
    t, deltas, valid = sample_rays(origins, directions, field.aabb, settings, key, randomize, step)
    points = origins[:, None, :] + t[..., None] * directions[:, None, :]
    flat_pts = points.reshape(-1, 3)
    keep = valid.reshape(-1)
    if occupancy is not None:
        keep = keep & occupancy(flat_pts)
    per_sample = () if times is None else (jnp.broadcast_to(times[:, None], (B, N)).reshape(-1),)
    dens = compact(keep, settings.budget(settings.density_budget, B))
    shared = hasattr(field, "density_and_features")  # features computed once, reused for colour
    if shared:
        sigma, flat_feat = evaluate_compacted(field.density_and_features, dens, B * N, flat_pts, *per_sample)
        sigma = sigma.reshape(B, N)
    else:
        sigma = evaluate_compacted(field.density, dens, B * N, flat_pts, *per_sample).reshape(B, N)
    sigma = jnp.where(valid, sigma, 0.0)
    weights, _ = jax.vmap(alpha_weights)(sigma, deltas)

    view = safe_normalize(directions)
    flat_dirs = jnp.broadcast_to(view[:, None, :], points.shape).reshape(-1, 3)
    shade_mask = weights > settings.weight_threshold
    shade = compact(shade_mask.reshape(-1), settings.budget(settings.color_budget, B))
    if shared:
        rgb = evaluate_compacted(field.rgb_from_features, shade, B * N, flat_feat, flat_dirs).reshape(B, N, 3)
    else:
        rgb = evaluate_compacted(field.rgb, shade, B * N, flat_pts, flat_dirs, *per_sample).reshape(B, N, 3)

    out = jax.vmap(composite, in_axes=(0, 0, 0, None))(weights, rgb, t, settings.background)
    out.update(weights=weights, t=t, sigma=sigma, occupied=dens.count,
               ray_density_samples=keep.reshape(B, N).sum(-1), ray_color_samples=shade_mask.sum(-1),
               density_evals=jnp.minimum(dens.count, dens.valid.size),
               color_evals=jnp.minimum(shade.count, shade.valid.size),
               density_overflow=dens.overflow, color_overflow=shade.overflow)
    return out


#: The statistics :func:`render_rays` returns besides its images: samples occupied, evaluated, past the budgets.
RENDER_COUNTS = ("occupied", "density_evals", "color_evals", "density_overflow", "color_overflow")


def render_counts(out: dict) -> dict:
    """The :data:`RENDER_COUNTS` of a :func:`render_rays` output, for a step's logs (budgets grow from them)."""
    return {k: out[k] for k in RENDER_COUNTS}
