"""NeuS rendering of signed distance fields (Wang et al., NeurIPS 2021) and ray-surface intersection.

Opacity of a section (NeuS section 3.3, eq. 13, with the code's cosine annealing): the SDF at the
section ends is estimated from the mid-point value and the true cosine ``cos = <d, grad>``,

    iter_cos = -(relu(-cos / 2 + 1/2) (1 - r) + relu(-cos) r)        (r: cos_anneal_ratio)
    prev = sdf - iter_cos delta / 2,   next = sdf + iter_cos delta / 2
    alpha = clip((Phi(prev s) - Phi(next s)) / Phi(prev s), 0, 1),   Phi = sigmoid.

Computed as ``alpha = 1 - exp(log Phi(next s) - log Phi(prev s))`` with the log-difference formed
without cancellation, so it is exact where Phi underflows and finite (values and gradients) for any
sharpness. Since ``1 - alpha = exp(that difference)``, the transmittance is summed in log space.
Unlike the NeuS code we add no ``1e-5`` to numerator and denominator: this is the paper's formula.

:func:`surface_intersection` finds the first outside-to-inside crossing of each ray: a coarse march
gives a bracket, bisection (optimistix) refines it, and the implicit-function-theorem adjoint
(``optx.ImplicitAdjoint``) gives ``d depth / d parameters = -(d sdf / d params) / (d sdf / d t)``.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from ..fields.sdf import sdf_value_and_gradient
from ..math import safe_norm, safe_normalize
from .compositing import composite
from .sampling import ray_jitter, stratified

__all__ = ["neus_alpha", "neus_log_survival", "render_sdf_rays", "surface_intersection"]


def _log_sigmoid_difference(a, b, a_minus_b):
    """``log sigmoid(a) - log sigmoid(b)`` for a <= b without catastrophic cancellation.

    For b >= 0 it is ``softplus(-b) - softplus(-a)`` (softplus(-b) <= log 2); for b < 0 (so a < 0)
    it is ``(a - b) + softplus(b) - softplus(a)`` with both softplus terms below log 2 and ``a - b``
    passed in, computed directly rather than by subtracting two large numbers.
    """
    pos = jax.nn.softplus(-b) - jax.nn.softplus(-a)
    neg = a_minus_b + jax.nn.softplus(b) - jax.nn.softplus(a)
    return jnp.where(b >= 0, pos, neg)


def _iter_cos(grad_dot_dir, cos_anneal_ratio):
    """NeuS' annealed cosine, always <= 0 (the SDF is taken to decrease along the section)."""
    r = cos_anneal_ratio
    return -(jax.nn.relu(-grad_dot_dir * 0.5 + 0.5) * (1.0 - r) + jax.nn.relu(-grad_dot_dir) * r)


def neus_log_survival(sdf, grad_dot_dir, deltas, inv_s, cos_anneal_ratio=1.0):
    """``log(1 - alpha) = min(log Phi(next s) - log Phi(prev s), 0)`` of NeuS' sections (see module doc)."""
    half = _iter_cos(grad_dot_dir, cos_anneal_ratio) * deltas * 0.5
    a = (sdf + half) * inv_s   # next
    b = (sdf - half) * inv_s   # prev
    return jnp.minimum(_log_sigmoid_difference(a, b, 2.0 * half * inv_s), 0.0)


def neus_alpha(sdf, grad_dot_dir, deltas, inv_s, cos_anneal_ratio=1.0):
    """NeuS' discrete opacity in [0, 1] of sections with mid-point SDF ``sdf``, true cosine
    ``grad_dot_dir = <d, grad sdf>``, lengths ``deltas`` and sharpness ``inv_s`` (all broadcast)."""
    return jnp.clip(-jnp.expm1(neus_log_survival(sdf, grad_dot_dir, deltas, inv_s, cos_anneal_ratio)), 0.0, 1.0)


def _field_geometry(field, x, active_levels):
    """SDF (P,), gradient (P, 3) and colour features (or None) of any SDF field."""
    kw = {} if active_levels is None else {"active_levels": active_levels}
    if hasattr(field, "geometry"):
        return field.geometry(x, **kw)
    if hasattr(field, "sdf_and_gradient"):
        return (*field.sdf_and_gradient(x, **kw), None)
    return (*sdf_value_and_gradient(lambda p: field.sdf(p, **kw), x), None)


def _field_rgb(field, x, grad, feats, d, active_levels):
    if feats is not None and hasattr(field, "rgb_from_geometry"):
        return field.rgb_from_geometry(x, grad, feats, d)
    kw = {} if active_levels is None else {"active_levels": active_levels}
    return field.rgb(x, d, **kw)


def render_sdf_rays(field, origins, directions, near, far, n_samples: int, key, randomize: bool,
                    cos_anneal_ratio=1.0, *, inv_s=None, active_levels=None, background=None):
    """Dense NeuS rendering of a batch of rays.

    Args:
        field: has ``sdf(x)`` (or ``sdf_and_gradient`` / ``geometry``), ``rgb(x, d)`` and, unless
            ``inv_s`` is given, an ``inv_s`` sharpness.
        origins, directions: (B, 3) rays (directions need not be unit; t is in their units).
        near, far: scalars or (B,) bounds. n_samples: static N. key: PRNG key of the jitter.
        randomize: stratified jitter (else bin centres). cos_anneal_ratio: NeuS' r in [0, 1].
        inv_s: optional sharpness overriding ``field.inv_s``. active_levels: passed to the field.
        background: optional (3,) colour behind the rays (black if None).

    Returns:
        dict with rgb (B, 3), depth (B,) (expected termination given termination, as ``composite``),
        opacity (B,), normal (B, 3) (weighted unit gradients), weights, alpha, transmittance (before
        each sample), sdf, t, deltas (B, N), sample_rgb and gradients (B, N, 3) (world-space SDF gradients, for the eikonal loss).
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    B, N = origins.shape[0], n_samples
    near = jnp.broadcast_to(jnp.asarray(near, origins.dtype), (B,))
    far = jnp.broadcast_to(jnp.asarray(far, origins.dtype), (B,))
    u = ray_jitter(key, B, N, randomize, per_sample=True).astype(origins.dtype)
    t, deltas = jax.vmap(stratified, in_axes=(0, 0, None, 0))(near, far, N, u)
    deltas = deltas * safe_norm(directions, axis=-1, keepdims=True)
    view = safe_normalize(directions)
    points = (origins[:, None, :] + t[..., None] * directions[:, None, :]).reshape(-1, 3)
    flat_view = jnp.broadcast_to(view[:, None, :], (B, N, 3)).reshape(-1, 3)

    sdf, grad, feats = _field_geometry(field, points, active_levels)
    s = field.inv_s if inv_s is None else inv_s
    cos = jnp.sum(grad * flat_view, axis=-1)
    log_surv = neus_log_survival(sdf.reshape(B, N), cos.reshape(B, N), deltas, s, cos_anneal_ratio)
    alpha = jnp.clip(-jnp.expm1(log_surv), 0.0, 1.0)
    excl = jnp.cumsum(log_surv, axis=-1) - log_surv          # log T_i = sum_{j<i} log(1 - alpha_j)
    weights = alpha * jnp.exp(excl)

    rgb = _field_rgb(field, points, grad, feats, flat_view, active_levels).reshape(B, N, 3)
    out = jax.vmap(composite, in_axes=(0, 0, 0, None))(weights, rgb, t, background)
    normals = safe_normalize(grad).reshape(B, N, 3)
    out.update(normal=jnp.sum(weights[..., None] * normals, axis=1), weights=weights, alpha=alpha,
               transmittance=jnp.exp(excl), sample_rgb=rgb, sdf=sdf.reshape(B, N), t=t, deltas=deltas,
               gradients=grad.reshape(B, N, 3))
    return out


def _first_crossing(values, t):
    """Bracket (lower, upper) and hit flag of the first ``values >= 0`` to ``values < 0`` step of one ray."""
    crossing = (values[:-1] >= 0) & (values[1:] < 0)
    i = jnp.argmax(crossing)
    return t[i], t[i + 1], jnp.any(crossing)


def _ray_residual(t, args):
    """SDF along the ray at distance t for hits; ``mid - t`` (root at the bracket's middle) for misses."""
    params, static, origin, direction, hit, mid = args
    sdf_fn = eqx.combine(params, static)
    value = sdf_fn((origin + t * direction)[None])[0]
    return jnp.where(hit, value, mid - t)


def surface_intersection(sdf_fn: Callable, origins, directions, near, far, n_coarse: int = 64, *,
                         rtol: float = 1e-6, atol: float = 1e-6, max_steps: int = 64):
    """First outside-to-inside SDF crossing of each ray, differentiable by the implicit adjoint.

    Args:
        sdf_fn: per-point SDF ``(P, 3) -> (P,)``, positive outside; a bound method of an equinox
            module (e.g. ``field.sdf``) or any pytree-callable whose array leaves are the parameters.
        origins, directions: (B, 3) rays; depth is in units of ``directions``.
        near, far: scalars or (B,) bounds. n_coarse: static coarse samples (inclusive of near, far).
        rtol, atol: bisection tolerances (interval width and |sdf|). max_steps: bisection cap.

    Returns:
        dict with depth (B,) (``far`` where no crossing), hit (B,) bool, points (B, 3) and normals
        (B, 3) (unit SDF gradients at the hit; 0 for misses). A ray that only grazes the surface
        between coarse samples, or starts inside it without leaving, is a miss. Gradients of depth
        flow to the array leaves of ``sdf_fn`` and to the rays through ``optx.ImplicitAdjoint``.
    """
    if n_coarse < 2:
        raise ValueError(f"n_coarse must be >= 2, got {n_coarse}")
    B = origins.shape[0]
    near = jnp.broadcast_to(jnp.asarray(near, origins.dtype), (B,))
    far = jnp.broadcast_to(jnp.asarray(far, origins.dtype), (B,))
    params, static = eqx.partition(sdf_fn, eqx.is_array)

    # Coarse march (no gradient: it only selects the bracket).
    frac = jnp.linspace(0.0, 1.0, n_coarse, dtype=origins.dtype)
    t_coarse = jax.lax.stop_gradient(near[:, None] + (far - near)[:, None] * frac)
    pts = jax.lax.stop_gradient(origins[:, None] + t_coarse[..., None] * directions[:, None])
    values = jax.lax.stop_gradient(sdf_fn(pts.reshape(-1, 3))).reshape(B, n_coarse)
    lower, upper, hit = jax.vmap(_first_crossing)(values, t_coarse)
    mid = 0.5 * (lower + upper)

    solver = optx.Bisection(rtol=rtol, atol=atol, flip=True)   # residual > 0 at lower, < 0 at upper
    adjoint = optx.ImplicitAdjoint(linear_solver=lx.SVD())       # finite for a vanishing d sdf / dt

    def solve(origin, direction, lo, hi, h, m):
        sol = optx.root_find(_ray_residual, solver, m, (params, static, origin, direction, h, m),
                             options={"lower": lo, "upper": hi}, max_steps=max_steps, adjoint=adjoint,
                             throw=False)
        return sol.value

    t_hit = jax.vmap(solve)(origins, directions, lower, upper, hit, mid)
    depth = jnp.where(hit, t_hit, far)
    points = origins + depth[:, None] * directions
    _, grad = sdf_value_and_gradient(sdf_fn, points)
    normals = jnp.where(hit[:, None], safe_normalize(grad), 0.0)
    return {"depth": depth, "hit": hit, "points": points, "normals": normals}
