"""Numerical-stability catalogue: hard inputs for every renderer, loss and metric of frugal_jax.

Each entry of ``CATALOGUE`` names one hazard (huge densities, zero steps, rays missing or grazing
the box, NeuS sharpness 1e4, zero-photon transients, degenerate cameras, points behind cameras,
tiny / odd wavelet planes, empty occupancy grids, ...). Its ``run`` evaluates the library in
float32 (the training precision) and returns

* ``values``: the float32 results, which must be finite;
* ``grads``: gradients (``jax.grad`` / ``jax.jacfwd`` / ``jax.jacrev``) with respect to what a
  training step differentiates (densities, colours, SDF values and sharpness, depths, field
  parameters), which must be finite too; NumPy-only code (pose generation, photon simulation)
  is never differentiated and says so in ``no_grad``;
* ``oracle``: a float64 reference for (a subset of) the values, computed independently in NumPy
  or by a closed form, never by the function under test.

Oracles are evaluated at the float32-rounded inputs (cast back to float64), so they measure the
float32 algorithm, not the rounding of the inputs. The tolerance is 1e-4 of one of three kinds,
chosen per case and explained in ``why``:

* ``abs``: ``|x - ref| <= 1e-4`` (quantities of order one: colours, opacities, losses in [0, 2]);
* ``rel``: ``|x - ref| <= 1e-4 |ref|`` (quantities of large or arbitrary magnitude);
* ``mixed``: ``|x - ref| <= 1e-4 max(1, |ref|)`` (arrays mixing both).

jax_enable_x64 is never switched on here: it would change the other tests' dtypes.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import pywt

from frugal_jax import cameras, wavelets
from frugal_jax.data import photons
from frugal_jax.fields.hashgrid import HashGrid
from frugal_jax.fields.sdf import eikonal_loss, inv_s_from_variance
from frugal_jax.losses import fewshot, reprojection as rp
from frugal_jax.losses.crossscale import GeometricAdaptation
from frugal_jax.losses.planes import plane_tv, time_smoothness
from frugal_jax.losses.transient import MonoDepth, hdr_transient_l1, interval_variance
from frugal_jax.metrics import abs_rel, delta1, depth_l1, depth_rmse, mse_to_psnr, psnr, sq_rel, ssim, transient_iou
from frugal_jax.render import compositing, neus, transient
from frugal_jax.render.occupancy import OccupancyGrid, compact, dilate, evaluate_compacted, occupied_bounds
from frugal_jax.render.volume import RenderSettings, render_rays

TOL = 1e-4


def jitted(fn):
    """Run a zero-argument function under one jit: one XLA compile per case instead of one per eager op."""
    return eqx.filter_jit(fn)()
f32 = lambda x: jnp.asarray(x, jnp.float32)
up64 = lambda x: np.asarray(np.asarray(x, np.float32), np.float64)  # float32-rounded input, in float64


@dataclasses.dataclass
class Outcome:
    values: dict
    oracle: dict
    grads: dict
    no_grad: str | None = None  # why there is no gradient to check (NumPy-only code)


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    hazard: str
    tol: str  # "abs", "rel" or "mixed"
    why: str
    run: Callable[[], Outcome]


CATALOGUE: list[Case] = []


def case(name: str, tol: str, why: str):
    """Register the decorated function as a catalogue case; its docstring states the hazard."""
    def register(fn):
        CATALOGUE.append(Case(name, (fn.__doc__ or "").strip(), tol, why, fn))
        return fn
    return register


def _np_sigmoid_log(z):
    """log sigmoid(z) in float64 without overflow."""
    return -np.logaddexp(0.0, -z)


# =============================================================================================
# Compositing (render/compositing.py)
# =============================================================================================


def _np_alpha_weights(sigma, deltas):
    x = np.maximum(sigma, 0.0) * np.maximum(deltas, 0.0)
    alpha = -np.expm1(-x)
    trans = np.exp(-np.concatenate([[0.0], np.cumsum(x)[:-1]]))
    return alpha * trans, trans


def _np_composite(w, rgb, t, bg):
    acc = w.sum()
    colour = (w[:, None] * rgb).sum(0) + (1.0 - acc) * np.asarray(bg)
    depth = (w * t).sum() / acc if acc > 1e-10 else 0.0
    return colour, depth, acc


@eqx.filter_jit
def _composite_jit(f, loss, sigma, deltas, rgb):
    return f(sigma, deltas, rgb), jax.grad(loss, (0, 1, 2))(sigma, deltas, rgb)


def _composite_case(sigma, deltas, seed):
    rng = np.random.default_rng(seed)
    sigma, deltas = f32(sigma), f32(deltas)
    rgb = f32(rng.uniform(0, 1, (sigma.shape[0], 3)))
    t = f32(np.cumsum(np.asarray(deltas)) + 1.0)
    bg = (1.0, 1.0, 1.0)

    def f(s, d, c):
        w, tr = compositing.alpha_weights(s, d)
        out = compositing.composite(w, c, t, bg)
        return w, tr, out

    def loss(s, d, c):
        w, _, out = f(s, d, c)
        return jnp.sum(out["rgb"]) + out["depth"] + out["opacity"] + jnp.sum(w)

    (w, tr, out), (gs, gd, gc) = _composite_jit(f, loss, sigma, deltas, rgb)
    w64, tr64 = _np_alpha_weights(up64(sigma), up64(deltas))
    col64, dep64, acc64 = _np_composite(w64, up64(rgb), up64(t), bg)
    return Outcome(values=dict(weights=w, trans=tr, rgb=out["rgb"], depth=out["depth"], opacity=out["opacity"]),
                   oracle=dict(weights=w64, trans=tr64, rgb=col64, depth=dep64, opacity=acc64),
                   grads=dict(sigma=gs, deltas=gd, rgb=gc))


@case("composite_sigma_1e8", "mixed", "weights/colours are O(1) (abs) but depth is a distance (rel above 1)")
def _():
    """Densities up to 1e8 (and 1e8 right after a transparent stretch): exp(-x) underflows and the
    exclusive transmittance sum reaches 1e6; weights must stay a distribution, gradients finite."""
    sigma = np.array([0.0, 0.5, 1e8, 1e8, 3.0, 1e8, 0.0, 1e7])
    return _composite_case(sigma, np.full(8, 0.01), 0)


@case("composite_all_zero_density", "abs", "every output is 0, a colour or a distance of order 1")
def _():
    """All-zero densities: opacity 0, depth 0/0 (defined as 0 via safe_div), colour = background."""
    return _composite_case(np.zeros(8), np.full(8, 0.05), 1)


@case("composite_zero_deltas", "abs", "weights are exactly 0 and colour is the background")
def _():
    """Zero step sizes (samples outside the box, empty rays) even under sigma = 1e8: sigma * delta = 0,
    and d/d delta = sigma must not overflow."""
    return _composite_case(np.array([1e8, 1e8, 0.0, 5.0, 1e8, 1.0, 0.0, 1e8]), np.zeros(8), 2)


# =============================================================================================
# Volume renderer (render/volume.py, sampling.py, occupancy.py)
# =============================================================================================


class ConstantField(eqx.Module):
    """Constant density and colour everywhere (array leaves: the field's parameters)."""

    aabb: jax.Array
    sigma: jax.Array
    colour: jax.Array

    def density(self, x):
        return jnp.broadcast_to(self.sigma, x.shape[:-1])

    def rgb(self, x, d):
        return jnp.broadcast_to(self.colour, x.shape)


AABB = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
BOX_SETTINGS = RenderSettings(n_samples=48, near=0.0, far=10.0, step=0.07, background=(1.0, 1.0, 1.0))
COLOUR = np.array([0.2, 0.5, 0.9])


def _box_rays():
    """Through the centre, an oblique hit, pointing away (miss), parallel outside (miss), along the
    min face y = -1 (grazing, inside by the slab convention), along the max face y = 1 (grazing,
    a miss), touching the box edge x = y = 1 only (t_in == t_out), axis-aligned from inside."""
    s = 1.0 / np.sqrt(2.0)
    o = np.array([[-3, 0, 0], [-3, 0.3, -0.2], [-3, 0, 0], [-3, 2, 0], [-3, -1, 0], [-3, 1, 0], [-1, 3, 0],
                  [0, 0, 0]], np.float64)
    d = np.array([[1, 0, 0], [0.9, 0.1, 0.05], [-1, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0], [s, -s, 0],
                  [0, 0, 1]], np.float64)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return f32(o), f32(d)


def _np_box_render(o, d, sigma, colour, settings, keep=None):
    """Float64 TensoRF box marching + compositing of a constant field (the renderer's conventions)."""
    rgbs, depths, accs = [], [], []
    for i in range(o.shape[0]):
        dd = np.where(np.abs(d[i]) < 1e-9, np.where(d[i] < 0, -1e-9, 1e-9), d[i])
        ta, tb = (AABB[0] - o[i]) / dd, (AABB[1] - o[i]) / dd
        t_in, t_out = np.max(np.minimum(ta, tb)), np.min(np.maximum(ta, tb))
        start = np.clip(t_in, settings.near, settings.far)
        t = start + settings.step * (np.arange(settings.n_samples) + 0.5)
        valid = (t < min(t_out, settings.far)) & (t_in < t_out)
        if keep is not None:
            valid = valid & keep
        deltas = np.where(valid, settings.step, 0.0) * np.linalg.norm(d[i])
        w, _ = _np_alpha_weights(np.where(valid, sigma, 0.0), deltas)
        c, dep, acc = _np_composite(w, np.tile(colour, (len(t), 1)), t, settings.background)
        rgbs.append(c), depths.append(dep), accs.append(acc)
    return np.array(rgbs), np.array(depths), np.array(accs)


@eqx.filter_jit
def _render_and_grad(field, grid, o, d, settings):
    def loss(fld):
        out = render_rays(fld, grid, o, d, jax.random.PRNGKey(0), settings, False)
        return jnp.sum(out["rgb"]) + jnp.sum(out["depth"]) + jnp.sum(out["opacity"]), out

    (_, out), g = eqx.filter_value_and_grad(loss, has_aux=True)(field)
    return out, g


def _volume_case(sigma, grid=None, settings=BOX_SETTINGS, rays=None, keep=None):
    o, d = _box_rays() if rays is None else rays
    field = ConstantField(f32(AABB), f32(sigma), f32(COLOUR))
    out, g = _render_and_grad(field, grid, o, d, settings)
    rgb64, dep64, acc64 = _np_box_render(up64(o), up64(d), float(np.float32(sigma)), up64(COLOUR), settings, keep)
    return Outcome(values=dict(rgb=out["rgb"], depth=out["depth"], opacity=out["opacity"], weights=out["weights"]),
                   oracle=dict(rgb=rgb64, depth=dep64, opacity=acc64),
                   grads=dict(sigma=g.sigma, colour=g.colour))


@case("volume_box_miss_and_grazing", "abs", "colours and opacities are O(1); depths are < 10, well inside 1e-4 "
      "absolute at float32's 1e-6 relative resolution")
def _():
    """Rays missing the box, parallel to it, grazing a face (zero direction components nudged to 1e-9,
    slab distances of 2e9) or touching an edge only (t_in == t_out): no NaN from 0 * inf in the slab
    test, misses render the background with depth 0 and zero gradients."""
    out = _volume_case(3.0)
    opac = np.asarray(out.values["opacity"])
    assert np.all(opac[[2, 3, 5, 6]] == 0.0) and np.all(opac[[0, 1, 4, 7]] > 0.5)  # misses vs hits
    return out


@case("volume_sigma_1e8", "abs", "opacity is exactly 1, colour the field's, depth the first sample's (< 10)")
def _():
    """A field of density 1e8 everywhere: the first sample in the box is opaque (alpha = 1 in float32),
    the transmittance underflows to 0 after it; d/d sigma must not be inf * 0."""
    return _volume_case(1e8)


@case("volume_empty_occupancy_grid", "abs", "outputs are exactly the background colour, depth 0, opacity 0")
def _():
    """An all-empty occupancy grid: nothing survives skipping, compaction has count 0, every sample is
    scattered back as density 0; the render is the background with finite (zero) gradients."""
    grid = OccupancyGrid(mask=jnp.zeros((8, 8, 8), bool), aabb=f32(AABB))
    out = _volume_case(3.0, grid=grid, keep=np.zeros(BOX_SETTINGS.n_samples, bool))
    assert np.all(np.asarray(out.values["weights"]) == 0.0)
    return out


@case("volume_zero_length_stratified", "abs", "colour = background, depth 0, opacity 0 exactly")
def _():
    """near == far with stratified sampling (NDC scenes): every bin width, hence every delta, is 0."""
    settings = RenderSettings(n_samples=8, near=1.0, far=1.0, sampling="stratified", background=(0.3, 0.3, 0.3))
    o, d = _box_rays()
    field = ConstantField(f32(AABB), f32(1e8), f32(COLOUR))
    out, g = _render_and_grad(field, None, o, d, settings)
    n = o.shape[0]
    return Outcome(values=dict(rgb=out["rgb"], depth=out["depth"], opacity=out["opacity"]),
                   oracle=dict(rgb=np.full((n, 3), 0.3), depth=np.zeros(n), opacity=np.zeros(n)),
                   grads=dict(sigma=g.sigma, colour=g.colour))


@case("occupancy_empty_grid_and_corners", "abs", "flags, counts and box corners are exact small numbers")
def _():
    """Empty occupancy grids: queries (including points exactly on the box corners, and outside) are all
    empty, occupied_bounds falls back to the box (no +-inf), compaction of nothing has count 0 and
    scatters zeros, dilation of an empty mask stays empty; gradients through the scatter are finite."""
    aabb = f32(AABB)
    grid = OccupancyGrid(mask=jnp.zeros((5, 4, 3), bool), aabb=aabb)
    pts = f32(np.concatenate([AABB, [[1.0, -1.0, 1.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]]))
    full = OccupancyGrid(mask=jnp.ones((5, 4, 3), bool), aabb=aabb)
    x = f32(np.random.default_rng(3).normal(size=(5, 3)))

    def compute():
        flags = grid(pts)
        c = compact(flags, 6)

        def scattered(xx):
            return evaluate_compacted(lambda p: jnp.sum(p * p, -1) * 1e8, c, 5, xx)

        g = jax.grad(lambda xx: jnp.sum(scattered(xx)))(x)
        return (flags, full(pts), dilate(grid.mask), c, scattered(x), g, occupied_bounds(grid), grid.fraction)

    flags, full_flags, dilated, c, vals, g, bounds, fraction = jitted(compute)
    assert not bool(jnp.any(flags)) and bool(jnp.all(full_flags[:4])) and not bool(full_flags[4])
    assert not bool(jnp.any(dilated))
    assert int(c.count) == 0 and int(c.overflow) == 0 and not bool(jnp.any(c.valid))
    return Outcome(values=dict(bounds=bounds, scattered=vals, fraction=fraction),
                   oracle=dict(bounds=AABB, scattered=np.zeros(5), fraction=0.0),
                   grads=dict(points=g))


# =============================================================================================
# NeuS (render/neus.py)
# =============================================================================================


def _np_neus_log_survival(sdf, cos, deltas, s, r):
    """log(1 - alpha) of NeuS' sections in float64 via log sigmoid differences (closed form)."""
    iter_cos = -(np.maximum(-cos * 0.5 + 0.5, 0.0) * (1.0 - r) + np.maximum(-cos, 0.0) * r)
    prev, nxt = sdf - iter_cos * deltas * 0.5, sdf + iter_cos * deltas * 0.5
    return np.minimum(_np_sigmoid_log(nxt * s) - _np_sigmoid_log(prev * s), 0.0)


@case("neus_alpha_sharpness_1e4", "abs", "alpha is an opacity in [0, 1]")
def _():
    """NeuS section opacity at sharpness inv_s in {1e2, 1e3, 1e4}: sigmoid(sdf * s) under/overflows,
    the ratio Phi(next)/Phi(prev) is 0/0 deep inside; zero-length sections and sections tangent to
    the surface (cos = 0) are transparent; gradients in sdf, cos, deltas and inv_s stay finite."""
    sdf = np.array([0.0, 1e-6, -1e-6, 1e-4, -1e-4, 0.01, -0.01, 1.0, -1.0, 50.0, -50.0, 0.0])
    cos = np.array([-1.0, -1.0, -1.0, -0.5, -0.5, -1.0, -1.0, 0.0, -1.0, -1.0, -1.0, 0.0])
    deltas = np.array([0.01, 0.01, 0.01, 0.001, 0.001, 0.02, 0.02, 0.05, 0.05, 0.01, 0.0, 0.01])
    n = sdf.size
    sdf, cos, deltas = (f32(np.tile(a, 3)) for a in (sdf, cos, deltas))
    s = f32(np.repeat([1e2, 1e3, 1e4], n))
    r = f32(np.full(3 * n, 1.0))
    alpha, grads = jitted(lambda: (neus.neus_alpha(sdf, cos, deltas, s, r), jax.grad(
        lambda *a: jnp.sum(neus.neus_alpha(*a, r)), (0, 1, 2, 3))(sdf, cos, deltas, s)))
    ref = -np.expm1(_np_neus_log_survival(up64(sdf), up64(cos), up64(deltas), up64(s), 1.0))
    assert float(alpha[n - 1]) == 0.0 and float(alpha[10]) == 0.0  # tangent / zero-length sections
    return Outcome(values=dict(alpha=alpha), oracle=dict(alpha=np.clip(ref, 0.0, 1.0)),
                   grads=dict(zip(("sdf", "cos", "deltas", "inv_s"), grads)))


class Sphere(eqx.Module):
    """Exact SDF |x| - r of a centred sphere with a constant colour; radius is the parameter."""

    radius: jax.Array
    inv_s: float = 1e4

    def sdf(self, x):
        return jnp.sqrt(jnp.sum(x * x, -1)) - self.radius

    def rgb(self, x, d):
        return jnp.full(x.shape, 0.25)


def _sphere_rays():
    """From z = -3 along +z at impact parameters: centre, 0.5, 0.99 (near tangent), 1 (tangent), 1.5 (miss)."""
    impact = np.array([0.0, 0.5, 0.99, 1.0, 1.5])
    o = np.stack([impact, np.zeros_like(impact), np.full_like(impact, -3.0)], -1)
    return f32(o), f32(np.tile([0.0, 0.0, 1.0], (impact.size, 1)))


def _np_neus_render(o, d, radius, s, near, far, n):
    """Dense NeuS rendering (bin centres, r = 1) of the exact sphere in float64."""
    t = near + (far - near) * (np.arange(n) + 0.5) / n
    deltas = np.full(n, (far - near) / n) * np.linalg.norm(d, axis=-1, keepdims=True)
    view = d / np.linalg.norm(d, axis=-1, keepdims=True)
    p = o[:, None] + t[None, :, None] * d[:, None]
    norm = np.linalg.norm(p, axis=-1)
    sdf = norm - radius
    cos = np.sum(p / norm[..., None] * view[:, None], -1)
    ls = _np_neus_log_survival(sdf, cos, deltas, s, 1.0)
    alpha = -np.expm1(ls)
    w = alpha * np.exp(np.cumsum(ls, -1) - ls)
    acc = w.sum(-1)
    depth = np.where(acc > 1e-10, (w * t).sum(-1) / np.maximum(acc, 1e-300), 0.0)
    return np.tile(0.25 * acc[:, None], (1, 3)), depth, acc


@case("neus_render_tangent_and_missing_rays_s1e4", "abs", "colours/opacities are O(1); depths < 6 in a "
      "well-conditioned float32 range")
def _():
    """render_sdf_rays at inv_s = 1e4 on rays through the centre, near-tangent, exactly tangent (the SDF
    touches 0 with cos = 0) and missing the sphere: values and d/d(radius, inv_s) finite."""
    o, d = _sphere_rays()
    sphere = Sphere(f32(1.0))

    @eqx.filter_jit
    def run(sph, s):
        def loss(sph, s):
            out = neus.render_sdf_rays(sph, o, d, 0.0, 6.0, 64, jax.random.PRNGKey(0), False, inv_s=s)
            return jnp.sum(out["rgb"]) + jnp.sum(out["depth"]) + jnp.sum(out["normal"]), out
        (_, out), g = jax.value_and_grad(loss, (0, 1), has_aux=True)(sph, s)
        return out, g

    out, (g_sph, g_s) = run(sphere, f32(1e4))
    rgb64, dep64, acc64 = _np_neus_render(up64(o), up64(d), 1.0, 1e4, 0.0, 6.0, 64)
    return Outcome(values=dict(rgb=out["rgb"], depth=out["depth"], opacity=out["opacity"], normal=out["normal"]),
                   oracle=dict(rgb=rgb64, depth=dep64, opacity=acc64),
                   grads=dict(radius=g_sph.radius, inv_s=g_s))


@case("surface_intersection_tangent_and_miss", "mixed", "depths (< 6) absolute; the depth Jacobian reaches "
      "-7 near tangency, so it is compared relative above 1")
def _():
    """Ray-SDF intersection for rays hitting, nearly tangent (d sdf / dt ~ 0.14; a chord of 0.28), exactly tangent (never
    crosses: a miss), missing and starting inside: depth = far for misses, normals 0, and the
    implicit-function gradient d depth / d radius = -r / sqrt(r^2 - p^2) finite (0 for misses)."""
    o, d = _sphere_rays()
    o = jnp.concatenate([o, f32([[0.0, 0.0, 0.5]])])
    d = jnp.concatenate([d, f32([[0.0, 0.0, 1.0]])])

    @eqx.filter_jit
    def run(sph):
        out = neus.surface_intersection(sph.sdf, o, d, 0.0, 6.0, 64)
        jac = jax.jacrev(lambda s: neus.surface_intersection(s.sdf, o, d, 0.0, 6.0, 64)["depth"])(sph).radius
        return out, jac

    out, jac = run(Sphere(f32(1.0)))
    p = up64(o)[:, 0]
    hit = np.array([True, True, True, False, False, False])
    assert np.array_equal(np.asarray(out["hit"]), hit)
    safe = np.where(hit, 1.0 - p ** 2, 1.0)
    depth64 = np.where(hit, 3.0 - np.sqrt(safe), 6.0)
    jac64 = np.where(hit, -1.0 / np.sqrt(safe), 0.0)
    return Outcome(values=dict(depth=out["depth"], normals=out["normals"], jac=jac),
                   oracle=dict(depth=depth64, jac=jac64), grads=dict(radius=jac))


# =============================================================================================
# Transients (render/transient.py, data/photons.py, metrics/transient.py)
# =============================================================================================


def _np_transient(t, alpha, trans, rgb, n_bins, bw, t0=0.0, min_d=transient.MIN_DISTANCE):
    out = np.zeros((t.shape[0], n_bins, rgb.shape[-1]))
    amp = trans ** 2 * alpha / np.maximum(t, min_d) ** 2
    for b in range(t.shape[0]):
        for i in range(t.shape[1]):
            x = (2.0 * t[b, i] - t0) / bw
            k = int(np.floor(np.clip(x, -1.0, n_bins)))
            f = np.clip(x, -1.0, n_bins) - k
            for kk, share in ((k, 1.0 - f), (k + 1, f)):
                if 0 <= kk < n_bins:
                    out[b, kk] += share * amp[b, i] * rgb[b, i]
    return out


def _transient_grads(t, alpha, trans, rgb, n_bins, bw, loss=lambda y: jnp.sum(y)):
    f = lambda *a: loss(transient.render_transient(*a, n_bins, bw))
    return dict(zip(("t", "alpha", "transmittance", "rgb"), jax.grad(f, (0, 1, 2, 3))(t, alpha, trans, rgb)))


@case("transient_sample_on_bin_edges", "rel", "the 1/r^2 amplitudes span 1 to 1e6 (r = 1 mm), so relative")
def _():
    """Splatting of samples exactly on bin edges (index k + 1/2: half to each neighbour), exactly on bin
    centres (frac = 0), on the first edge -1/2 (half dropped), on the last centre (the right share
    falls off the end) and at r = 0 (the 1/r^2 clamp): exact shares, finite d/dt at the kinks."""
    bw, n_bins = 0.25, 8  # binary-exact edges: 2 t / bw = k + 1/2 exactly in float32
    idx = np.array([[2.5, 3.0, -0.5, 7.0, 0.0, 4.5]])
    t = f32(idx * bw / 2.0)
    alpha = f32([[0.3, 0.5, 0.7, 0.2, 0.9, 0.1]])
    trans = f32([[1.0, 0.7, 0.35, 0.9, 1.0, 0.5]])
    rgb = f32(np.random.default_rng(4).uniform(0.1, 1.0, (1, 6, 3)))
    y, hist, grads = jitted(lambda: (transient.render_transient(t, alpha, trans, rgb, n_bins, bw),
                                     transient.weight_histogram(t, alpha, n_bins, bw),
                                     _transient_grads(t, alpha, trans, rgb, n_bins, bw)))
    ref = _np_transient(up64(t), up64(alpha), up64(trans), up64(rgb), n_bins, bw)
    # weight histogram: the same splat of the unsquared weights (no fall-off)
    h64 = np.zeros((1, n_bins))
    for i, x in enumerate(idx[0]):
        k = int(np.floor(x))
        for kk, share in ((k, 1.0 - (x - k)), (k + 1, x - k)):
            if 0 <= kk < n_bins:
                h64[0, kk] += share * float(np.float32(alpha[0, i]))
    nz = ref != 0
    out = Outcome(values=dict(transient_nonzero=np.asarray(y)[nz], hist=hist),
                  oracle=dict(transient_nonzero=ref[nz], hist=h64), grads=grads)
    assert np.array_equal(np.asarray(y) != 0, nz)  # the dropped shares are exactly 0
    return out


@case("transient_zero_photons_log1p", "abs", "everything is exactly 0 (the loss and the transient)")
def _():
    """Zero-photon transients: all-zero opacity renders an all-zero transient; the HDR transient loss
    L1(log(1 + x)) (losses.transient) at log(1 + 0) against an all-zero target, and the transient IoU of two empty transients
    (defined 1), have finite gradients, also with samples at r = 0 (the 1/r^2 clamp)."""
    t = f32([[0.0, 0.2, 0.5, 1.0], [0.0, 0.0, 0.0, 0.0]])
    zeros = jnp.zeros_like(t)
    rgb = jnp.ones(t.shape + (3,), jnp.float32)
    gt = jnp.zeros((2, 16, 3), jnp.float32)
    log_loss = lambda y: hdr_transient_l1(y, gt, jnp.ones(2, bool))  # noqa: E731

    def compute():
        y = transient.render_transient(t, zeros, jnp.ones_like(t), rgb, 16, 0.125, sigma_bins=1.0)
        grads = _transient_grads(t, zeros, jnp.ones_like(t), rgb, 16, 0.125, log_loss)
        grads["iou_pred"] = jax.grad(lambda p: transient_iou(p, gt))(y)
        return dict(transient=y, loss=log_loss(y), iou=transient_iou(y, gt),
                    time_integrated=transient.time_integrated(y)), grads

    values, grads = jitted(compute)
    return Outcome(values=values,
                   oracle=dict(transient=np.zeros((2, 16, 3)), loss=0.0, iou=1.0, time_integrated=np.zeros((2, 3))),
                   grads=grads)


@case("surface_losses_degenerate", "mixed", "closed forms of empty weights and a constant depth prior")
def _():
    """Surface-method losses on degenerate input: the weight variance of all-zero weights (an empty
    patch ray) and of one weight 1e8 times larger than the rest, and MonoSDF's scale-shift depth
    loss against a constant prior (the least-squares system is singular) and an empty mask."""
    t = f32([[2.0, 3.0, 4.0], [2.0, 3.0, 4.0]])
    deltas = jnp.ones_like(t)
    w = f32([[0.0, 0.0, 0.0], [1e-8, 1.0, 1e-8]])
    centre = f32([3.0, 3.0])
    depth = f32([2.0, 3.0, 4.0, 5.0])
    flat = f32([3.0, 3.0, 3.0, 3.0])
    term = MonoDepth()

    def compute():
        var = interval_variance(w, t, deltas, centre)
        rendered = lambda d: {"depth": d}  # noqa: E731
        mono = term(rendered(depth), {"mono_depth": flat, "mono_mask": jnp.ones(4, bool)}, None)
        empty = term(rendered(depth), {"mono_depth": flat, "mono_mask": jnp.zeros(4, bool)}, None)
        grads = dict(var=jax.grad(lambda x: interval_variance(x, t, deltas, centre).sum())(w),
                     mono=jax.grad(lambda d: term(rendered(d), {"mono_depth": flat,
                                                                 "mono_mask": jnp.ones(4, bool)}, None))(depth))
        return dict(var=var, mono=mono, empty=empty), grads

    values, grads = jitted(compute)
    # singular fit: w = 0 and q = mean(depth) = 3.5, so the loss is the depth's variance 1.25
    ref_var = np.array([0.0, 1e-8 * (1 + 1 / 12) * 2 + 1 / 12])
    return Outcome(values=values, oracle=dict(var=ref_var, mono=1.25, empty=0.0), grads=grads)


@case("transient_iou_empty_and_disjoint", "abs", "IoU is in [0, 1]")
def _():
    """Transient IoU with an empty prediction against a lit target (0, not 0/0), two disjoint signals
    (0) and negative noise clipped at 0; the gradient w.r.t. the prediction is finite."""
    rng = np.random.default_rng(5)
    gt = f32(np.concatenate([rng.uniform(0, 1, (1, 8, 3)), np.zeros((1, 8, 3))], 1))
    cases = dict(empty=jnp.zeros_like(gt), disjoint=f32(np.concatenate([np.zeros((1, 8, 3)), np.ones((1, 8, 3))], 1)),
                 negative=-gt)
    vals, grads = jitted(lambda: ({k: transient_iou(p, gt) for k, p in cases.items()},
                                  {k: jax.grad(lambda p: transient_iou(p, gt))(p) for k, p in cases.items()}))
    return Outcome(values=vals, oracle=dict(empty=0.0, disjoint=0.0, negative=0.0), grads=grads)


@case("photons_zero_photon_budget", "abs", "photon counts and scales are exact integers / zeros")
def _():
    """Zero-photon simulation (NumPy): a target equal to the background's share gives scale 0; an all-zero
    transient at a zero target (no background) simulates to zeros; thinning to 0 ppp gives zeros;
    an unreachable target raises instead of dividing by zero."""
    rng = np.random.default_rng(6)
    x = rng.uniform(0, 1, (3, 8, 2))
    s = photons.photon_scale(x, 0.5 * 8 * 2, background=0.5)
    zeros = photons.simulate_counts(np.zeros((3, 8, 2)), 0.0, 0.0, rng)
    thinned = photons.thin_to_ppp(rng.poisson(3.0, (3, 8, 2)), 0.0, rng)
    with pytest.raises(ValueError):
        photons.photon_scale(np.zeros((3, 8, 2)), 10.0)
    return Outcome(values=dict(scale=np.float32(s), counts=zeros.astype(np.float32), thinned=thinned.astype(np.float32),
                               ppp=np.float32(photons.mean_ppp(zeros))),
                   oracle=dict(scale=0.0, counts=np.zeros((3, 8, 2)), thinned=np.zeros((3, 8, 2)), ppp=0.0),
                   grads={}, no_grad="NumPy data simulation: never differentiated by a training step")


# =============================================================================================
# Cameras (cameras.py)
# =============================================================================================


def _np_project(points, K, c2w):
    R, c = c2w[:3, :3], c2w[:3, 3]
    p = (points - c) @ R
    z = p[:, 2]
    zs = np.where(np.abs(z) > 1e-12, z, 1e-12)
    return np.stack([K[0, 0] * p[:, 0] / zs + K[0, 2], K[1, 1] * p[:, 1] / zs + K[1, 2]], -1), z


@case("look_at_degenerate_up_and_eye", "mixed", "rotations are O(1) (abs); projections of points on the camera "
      "plane reach 1e14 pixels (rel)")
def _():
    """look_at with up parallel (and anti-parallel, and within 1e-12) to the view direction: a valid
    right-handed orthonormal frame; eye == target refuses. The float32 projection of points into such
    a camera, including points on the camera plane (z = 0) and behind it, stays finite (value and
    d uv / d point)."""
    eye = np.array([0.0, 0.0, -2.0])
    poses = [cameras.look_at(eye, [0.0, 0.0, 0.0], up) for up in ([0, 0, 1], [0, 0, -1], [1e-12, 0, 1])]
    with pytest.raises(ValueError):
        cameras.look_at([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    for c2w in poses:
        R = c2w[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(R) - 1.0) < 1e-12
        np.testing.assert_allclose(R[:, 2], [0.0, 0.0, 1.0], atol=1e-12)
    K = cameras.intrinsics(50.0, 50.0, 16.0, 16.0)
    pts = f32([[0.1, 0.2, 1.0], [0.3, -0.2, -2.0], [0.5, 0.5, -3.0], [0.0, 0.0, 0.0]])  # in front, z = 0, behind
    c2w = poses[0]
    Kj, cj = f32(K), f32(c2w)
    (uv, z), g = jitted(lambda: (cameras.project(pts, Kj, cj), jax.jacfwd(lambda p: cameras.project(p, Kj, cj)[0])(pts)))
    uv64, z64 = _np_project(up64(pts), K, up64(c2w))
    # Closed form: up is replaced by the world axis least aligned with forward = +z, i.e. x, so
    # right = z cross x = y and down = forward cross right = -x, for all three (near-)parallel ups.
    R_ref = np.stack([np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])] * 3)
    return Outcome(values=dict(R=np.float32(np.stack([c[:3, :3] for c in poses])), uv=uv, z=z),
                   oracle=dict(R=R_ref, uv=uv64, z=z64), grads=dict(points=g))


@case("ndc_rays_parallel_to_image_plane", "mixed", "NDC coordinates of parallel rays are ~1e9 (rel); the "
      "others and the NDC directions are O(1) (abs)")
def _():
    """ndc_rays for directions with d_z = 0 (parallel to the image plane: they never reach z = near) and
    d_z = 1e-12, next to ordinary rays: finite NDC origins/directions (the point at infinity is
    clamped far outside [-1, 1]) and finite d/d(origin, direction)."""
    W, H, fx, fy, near = 32, 24, 30.0, 28.0, 1.0
    o = f32([[0.0, 0.0, 0.0], [0.1, -0.2, 0.0], [0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.2, 0.1, -0.3]])
    d = f32([[0.1, 0.2, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 1e-12], [-0.3, 0.2, 0.9]])
    f = lambda o, d: cameras.ndc_rays(o, d, fx, fy, W, H, near)
    (o_ndc, d_ndc), (go, gd) = jitted(lambda: (f(o, d), jax.jacfwd(lambda o, d: jnp.concatenate(f(o, d), -1),
                                                                   (0, 1))(o, d)))
    # Oracle: the NDC map of the ray's point on z = near and of its point at infinity (Mildenhall et al.).
    o64, d64 = up64(o), up64(d)
    dz = np.where(np.abs(d64[:, 2]) < 1e-9, 1e-9, d64[:, 2])
    ax, ay = 2 * fx / W, 2 * fy / H
    p = o64 + ((near - o64[:, 2]) / dz)[:, None] * d64
    p[:, 2] = near
    ndc_o = np.stack([ax * p[:, 0] / near, ay * p[:, 1] / near, 1 - 2 * near / near + 0 * p[:, 2]], -1)
    ndc_inf = np.stack([ax * d64[:, 0] / dz, ay * d64[:, 1] / dz, np.ones(len(dz))], -1)
    return Outcome(values=dict(o=o_ndc, d=d_ndc), oracle=dict(o=ndc_o, d=ndc_inf - ndc_o),
                   grads=dict(origins=go, directions=gd))


# =============================================================================================
# Reprojection and cross-scale losses (losses/reprojection.py, crossscale.py)
# =============================================================================================

K_RP = np.array([[20.0, 0.0, 8.5], [0.0, 20.0, 8.5], [0.0, 0.0, 1.0]])
C2W_SRC = np.eye(4)
C2W_DST = cameras.look_at([0.0, 0.0, 5.0], [0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0])  # facing the source camera


def _np_bilinear(img, uv):
    H, W = img.shape[:2]
    x, y = uv[:, 0] - 0.5, uv[:, 1] - 0.5
    inside = (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    x, y = np.clip(np.nan_to_num(x), 0, W - 1), np.clip(np.nan_to_num(y), 0, H - 1)
    x0, y0 = np.clip(np.floor(x), 0, W - 2).astype(int), np.clip(np.floor(y), 0, H - 2).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    c = (img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx) * (1 - fy) + (img[y0 + 1, x0] * (1 - fx)
                                                                    + img[y0 + 1, x0 + 1] * fx) * fy
    return c, inside


def _np_patch_errors(src_rgb, uv, depth, img):
    P, n = uv.shape[:2]
    dirs = np.concatenate([(uv - K_RP[:2, 2]) / np.diag(K_RP)[:2], np.ones((P, n, 1))], -1)
    centre = dirs[:, n // 2] / np.linalg.norm(dirs[:, n // 2], axis=-1, keepdims=True) * depth[:, None]
    pts = centre[:, 2][:, None, None] * dirs  # fronto-parallel patch at the centre's z (source = world)
    R, c = C2W_DST[:3, :3], C2W_DST[:3, 3]
    p = (pts.reshape(-1, 3) - c) @ R
    front = p[:, 2] > rp.Z_EPS
    zs = np.where(front, p[:, 2], 1.0)
    uv_dst = np.stack([K_RP[0, 0] * p[:, 0] / zs + K_RP[0, 2], K_RP[1, 1] * p[:, 1] / zs + K_RP[1, 2]], -1)
    col, inside = _np_bilinear(img, uv_dst)
    valid = (front & inside).reshape(P, n, 1)
    sq = np.where(valid, (src_rgb - col.reshape(P, n, 3)) ** 2, 1.0)
    return np.sqrt(sq.mean(axis=(1, 2)))


@case("reprojection_points_behind_camera", "abs", "patch errors are RMS colour differences in [0, 1]")
def _():
    """Patch reprojection into a camera facing the source: centre depths putting the patch in front
    (2), exactly on the destination camera's plane (z' = 0), behind it (6 and 1e8) and at the source
    centre (0). Invalid pixels count the maximal error 1 with no division by z' ~ 0; d error / d depth
    is finite (the double where). The per-view variant used by crossscale agrees."""
    rng = np.random.default_rng(7)
    img = rng.uniform(0, 1, (16, 16, 3))
    depth = f32([2.0, 5.0, 6.0, 1e8, 0.0])
    off = np.asarray(rp.patch_offsets(3))
    uv = np.tile(np.array([8.5, 8.5]) + off, (5, 1, 1))
    src = rng.uniform(0, 1, (5, 9, 3))
    args = (f32(src), f32(uv))
    err_fn = lambda dep: rp.patch_reprojection_error(*args, dep, f32(K_RP), f32(C2W_SRC), f32(img), f32(K_RP),
                                                     f32(C2W_DST))
    Ks, cs, cd, ims = f32(np.tile(K_RP, (5, 1, 1))), f32(np.tile(C2W_SRC, (5, 1, 1))), f32(np.tile(C2W_DST, (5, 1, 1))), \
        f32(img[None])
    views_fn = lambda dep: rp.patch_reprojection_error_views(*args, dep, Ks, cs, ims, jnp.zeros(5, jnp.int32), Ks, cd)
    err, g, views, g_views = jitted(lambda: (err_fn(depth), jax.jacfwd(err_fn)(depth), views_fn(depth),
                                             jax.grad(lambda dep: jnp.sum(views_fn(dep)))(depth)))
    ref = _np_patch_errors(up64(src), up64(uv), up64(depth), up64(img))
    assert np.all(ref[1:4] == 1.0)
    return Outcome(values=dict(errors=err, errors_views=views), oracle=dict(errors=ref, errors_views=ref),
                   grads=dict(depth=g, depth_views=g_views))


@case("crossscale_nothing_accepted_and_ndc_infinity", "rel", "metric z of NDC t' near 1 reaches 1e6, so relative")
def _():
    """Geometric adaptation when no ray is accepted (all patch errors 1 > threshold: a 0/0 mean), and
    NDC depths t' at, beyond and below [0, 1] (t' = 1 is infinity; clipped to 1 - 1e-6): finite loss
    (exactly 0) and finite d/d depth."""
    t_ndc = f32([[0.0, 0.5, 0.999, 1.0, 1.5, -0.2], [0.1, 0.2, 0.3, 1.0, 1.0, 0.9]])
    errors = jnp.ones((2, 6), jnp.float32)

    def loss(t):
        z = rp.ndc_t_to_z(t, 1.0)
        pseudo = rp.select_pseudo_depth(errors, z, 0.9)
        return rp.geometric_adaptation_loss(z, pseudo.depth, pseudo.accepted, pseudo.weight), z, pseudo

    (value, z, pseudo), g, gz = jitted(lambda: (loss(t_ndc), jax.grad(lambda t: loss(t)[0])(t_ndc),
                                                jax.grad(lambda t: jnp.sum(rp.ndc_t_to_z(t, 1.0)))(t_ndc)))
    assert not bool(jnp.any(pseudo.accepted))
    t_max = float(np.float32(1.0 - 1e-6))  # the clip bound as float32 represents it
    z64 = 1.0 / (1.0 - np.clip(up64(t_ndc), 0.0, t_max))
    return Outcome(values=dict(z=z, loss=value), oracle=dict(z=z64, loss=0.0),  # rel on 0: exactly 0
                   grads=dict(depth=g, z_depth=gz))


@case("crossscale_geometric_adaptation_behind_camera", "abs", "the loss is a weighted mean of squared depth "
      "differences of O(1) depths (the 1e8 ray is never accepted)")
def _():
    """FrugalNeRF's GeometricAdaptation term end to end on two views facing each other: per scale, patches
    land in front of the other view, on its camera plane, behind it (1e8) or at the source centre;
    the error selects a scale, invalid patches are never accepted, and d loss / d depths is finite."""
    rng = np.random.default_rng(12)
    img = rng.uniform(0, 1, (2, 16, 16, 3))
    off = np.asarray(rp.patch_offsets(3))
    uv = np.tile(np.array([8.5, 8.5]) + off, (5, 1, 1))
    src_rgb = rng.uniform(0, 1, (5, 9, 3))
    depths = f32([[2.0, 5.0, 6.0, 1e8, 0.0], [2.5, 1.0, 5.0, 1e8, 3.0]])
    batch = dict(views=dict(images=f32(img), K=f32(np.stack([K_RP, K_RP])), c2w=f32(np.stack([C2W_SRC, C2W_DST]))),
                 patch=dict(src=jnp.zeros(5, jnp.int32), dst=jnp.ones(5, jnp.int32), uv=f32(uv), rgb=f32(src_rgb)))
    term = GeometricAdaptation(scale_weights=[1.0, 0.25], novel=False)
    loss = lambda d: term(dict(scales=[dict(depth=d[0]), dict(depth=d[1])]), batch, None)
    (value, logs), g = jitted(lambda: (loss(depths), jax.grad(lambda d: loss(d)[0])(depths)))
    # Oracle: the supplement's Eqs. 1-8 in float64.
    d64 = up64(depths)
    err = np.stack([_np_patch_errors(up64(src_rgb), up64(uv), d64[s], up64(img[1])) for s in range(2)])
    best = np.argmin(err, 0)
    e_best, pseudo = err[best, np.arange(5)], d64[best, np.arange(5)]
    acc = e_best < 0.9
    assert acc.any() and not acc[3]
    w = np.exp(-e_best) * acc
    ref = sum(sw * np.sum(w * (d64[s] - pseudo) ** 2) / acc.sum() for s, sw in enumerate([1.0, 0.25]))
    return Outcome(values=dict(loss=value, accept=logs["accept"]), oracle=dict(loss=ref, accept=acc.mean()),
                   grads=dict(depths=g))


# =============================================================================================
# Few-shot losses (losses/fewshot.py) and plane / grid regularisers
# =============================================================================================


def _np_distortion(w, e):
    mid = 0.5 * (e[1:] + e[:-1])
    return np.sum(w[:, None] * w[None] * np.abs(mid[:, None] - mid[None])) + np.sum(w * w * (e[1:] - e[:-1])) / 3


@case("distortion_degenerate_weights", "abs", "the loss is at most (sum w)^2 * ray length ~ O(1)")
def _():
    """mip-NeRF 360 distortion on degenerate weights: all zero, one-hot, one-hot next to a 1e-30
    weight (w^2 underflows float32), uniform, on a zero-length ray (all edges equal: normalize_edges is 0/0) and the
    Distortion term with normalize=True on coincident samples."""
    e = f32(np.linspace(2.0, 4.0, 9))
    same = jnp.full((9,), 3.0, jnp.float32)
    ws = dict(zero=np.zeros(8), onehot=np.eye(8)[3], denormal=np.r_[0.0, 1.0, 1e-30, 0.0, 0.0, 0.0, 0.0, 0.0],
              spread=np.full(8, 1 / 8))
    out = dict(t=jnp.full((2, 8), 3.0, jnp.float32), weights=f32(np.stack([ws["onehot"], ws["spread"]])))
    term = fewshot.Distortion(normalize=True)

    def compute():
        vals, grads = {}, {}
        for k, w in ws.items():
            for ename, edges in (("edges", e), ("zero_length", same)):
                vals[f"{k}_{ename}"] = fewshot.distortion(f32(w), edges if ename == "edges" else
                                                          fewshot.normalize_edges(edges))
                grads[f"{k}_{ename}"] = jax.grad(lambda ww, ee: fewshot.distortion(ww, fewshot.normalize_edges(ee)),
                                                 (0, 1))(f32(w), edges)
        vals["term_coincident"] = term(out, {}, None)
        grads["term_weights"] = jax.grad(lambda w: term(dict(out, weights=w), {}, None))(out["weights"])
        return vals, grads

    vals, grads = jitted(compute)
    oracle = {f"{k}_{en}": _np_distortion(up64(w), up64(e) if en == "edges" else np.zeros(9))
              for k, w in ws.items() for en in ("edges", "zero_length")}
    oracle["term_coincident"] = 0.0
    return Outcome(values=vals, oracle=oracle, grads=grads)


@case("occlusion_and_density_l1_sigma_1e8", "rel", "the penalties scale with sigma ~ 1e8")
def _():
    """FreeNeRF occlusion and the sample-density L1 at densities up to 1e8 (with the black/white
    prior on): sums of 1e8-sized terms must not overflow, gradients stay 1/(B N)."""
    rng = np.random.default_rng(8)
    sigma = f32(np.concatenate([np.full((2, 4), 1e8), rng.uniform(0, 10, (2, 12))], 1))
    rgb = f32([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5]])
    occ = lambda s: fewshot.occlusion_penalty(s, 3, fewshot.black_white_mask(rgb), 6)
    l1 = fewshot.density_l1_samples
    s64 = up64(sigma)
    mask = np.zeros((2, 16), bool)
    mask[:, :3] = True
    mask[0, :6] = True
    values, grads = jitted(lambda: (dict(occlusion=occ(sigma), l1=l1(sigma)),
                                    dict(occlusion=jax.grad(occ)(sigma), l1=jax.grad(l1)(sigma))))
    return Outcome(values=values, oracle=dict(occlusion=np.where(mask, s64, 0).mean(), l1=np.abs(s64).mean()),
                   grads=grads)


@case("pearson_depth_zero_variance", "abs", "1 - correlation lies in [0, 2]")
def _():
    """Pearson depth loss on constant rendered depth, constant monocular depth, both constant (zero
    variance: 0/0 correlation, defined 0, loss 1), and the grouped form with a one-ray group and an
    empty group; the gradient in the rendered depth stays finite (den floor sqrt(eps))."""
    rng = np.random.default_rng(9)
    mono = f32(rng.uniform(1, 3, 16))
    const = jnp.full((16,), 2.5, jnp.float32)
    pred = f32(rng.uniform(1, 3, 16))
    pairs = dict(const_pred=(const, mono), const_mono=(pred, jnp.full((16,), 0.7, jnp.float32)),
                 both=(const, const), affine=(pred, 3.0 * pred + 1.0))
    group = jnp.asarray(np.r_[np.zeros(15, int), 1])  # group 1 has one ray, group 2 none
    grouped = lambda p: fewshot.pearson_depth_loss_grouped(p, mono, group, 3)

    def compute():
        vals = {k: fewshot.pearson_depth_loss(a, b) for k, (a, b) in pairs.items()}
        grads = {k: jax.grad(fewshot.pearson_depth_loss)(a, b) for k, (a, b) in pairs.items()}
        vals["grouped"], grads["grouped"] = grouped(const), jax.grad(grouped)(const)
        return vals, grads

    vals, grads = jitted(compute)
    return Outcome(values=vals, oracle=dict(const_pred=1.0, const_mono=1.0, both=1.0, affine=0.0, grouped=1.0),
                   grads=grads)


@case("smoothness_and_tv_constant_inputs", "abs", "every regulariser is exactly 0 on constant inputs")
def _():
    """RegNeRF depth smoothness on constant patches, K-Planes plane TV, the time Laplacian (including a
    time axis too short for it) and a hash grid's TV on a constant table: 0 with zero gradients."""
    patches = jnp.full((3, 4, 4), 2.0, jnp.float32)
    plane = jnp.full((6, 5, 4), -0.3, jnp.float32)
    short = jnp.full((6, 2, 4), 1.0, jnp.float32)
    terms = dict(depth_smoothness=(fewshot.depth_smoothness, patches), plane_tv=(plane_tv, plane),
                 time_smoothness=(time_smoothness, plane), short_time=(time_smoothness, short))

    def compute():
        hg = HashGrid(AABB, key=jax.random.PRNGKey(0), n_levels=2, features_per_level=2, log2_table_size=8,
                      base_resolution=2, max_resolution=4)
        hg = eqx.tree_at(lambda h: h.table, hg, jnp.full(hg.table.shape, 0.1, jnp.float32))
        vals = {k: fn(x) for k, (fn, x) in terms.items()}
        grads = {k: jax.grad(fn)(x) for k, (fn, x) in terms.items()}
        vals["hash_tv"] = hg.total_variation()
        grads["hash_tv"] = eqx.filter_grad(lambda h: h.total_variation())(hg).table
        return vals, grads

    vals, grads = jitted(compute)
    return Outcome(values=vals, oracle={k: 0.0 for k in vals}, grads=grads)


@case("sparse_depth_nonpositive_and_empty_mask", "abs", "disparity errors of O(1) depths")
def _():
    """Sparse-depth disparity L1 with rendered depth 0 (empty rays) and negative, targets 0, and an
    empty mask (0/0 mean): 1/0 must not appear in the value or gradient."""
    pred = f32([0.0, -1.0, 2.0, 4.0])
    target = f32([2.0, 1.0, 0.0, 2.0])
    mask = jnp.array([True, True, False, True])
    loss = lambda p, m: fewshot.sparse_depth_loss(p, target, m)
    ref = np.mean([abs(0.0 - 0.5), abs(0.0 - 1.0), abs(0.25 - 0.5)])  # disparity 0 where depth <= 0
    empty = jnp.zeros(4, bool)
    values, grads = jitted(lambda: (dict(masked=loss(pred, mask), empty=loss(pred, empty)),
                                    dict(masked=jax.grad(loss)(pred, mask), empty=jax.grad(loss)(pred, empty))))
    return Outcome(values=values, oracle=dict(masked=ref, empty=0.0), grads=grads)


# =============================================================================================
# Metrics (metrics/image.py)
# =============================================================================================


@case("psnr_identical_and_mse_zero", "rel", "PSNR in dB spans 0 to 300, so relative")
def _():
    """mse_to_psnr at mse = 0 (+inf by the documented convention, never NaN) and at mse down to 1e-30
    (300 dB, finite, float32 keeps it); PSNR of identical images is +inf and of images 1e-6 apart is
    finite with a finite gradient. (No training step differentiates PSNR at exactly 0: it is logged.)"""
    rng = np.random.default_rng(10)
    a = f32(rng.uniform(0.2, 0.8, (8, 8, 3)))
    assert float(mse_to_psnr(0.0)) == np.inf and float(psnr(a, a)) == np.inf
    mse = f32([1e-30, 1e-12, 1e-4, 1.0])
    b = a + 1e-3
    vals, grads = jitted(lambda: (dict(mse_to_psnr=mse_to_psnr(mse), near_identical=psnr(b, a)),
                                  dict(mse=jax.vmap(jax.grad(mse_to_psnr))(mse), pred=jax.grad(lambda p: psnr(p, a))(b))))
    mse_b = np.mean((up64(b) - up64(a)) ** 2)
    return Outcome(values=vals, oracle=dict(mse_to_psnr=10 * np.log10(1 / up64(mse)),
                                            near_identical=10 * np.log10(1 / mse_b)), grads=grads)


@case("ssim_constant_images", "abs", "SSIM is in [-1, 1]")
def _():
    """SSIM of constant images (zero local variance: the structure term is c2 / c2): identical constants
    and all-zero images give 1, two different constants (2ab + c1) / (a^2 + b^2 + c1); finite
    gradients w.r.t. the prediction despite var = E[x^2] - E[x]^2 cancelling in float32."""
    c1 = 0.01 ** 2
    pairs = dict(same=(0.6, 0.6), zeros=(0.0, 0.0), different=(0.3, 0.7), black_white=(0.0, 1.0))
    img = lambda v: jnp.full((12, 13, 3), v, jnp.float32)
    vals, grads = jitted(lambda: ({k: ssim(img(a), img(b)) for k, (a, b) in pairs.items()},
                                  {k: jax.grad(lambda p, g: ssim(p, g))(img(a), img(b)) for k, (a, b) in pairs.items()}))
    ref = {k: (2 * up64(a) * up64(b) + c1) / (up64(a) ** 2 + up64(b) ** 2 + c1) for k, (a, b) in pairs.items()}
    return Outcome(values=vals, oracle=ref, grads=grads)


@case("depth_metrics_invalid_gt_and_zero_pred", "abs", "depth errors of O(1) depths and a fraction in [0, 1]")
def _():
    """Depth metrics with missing ground truth (0, inf, NaN: skipped, never divided by) and rendered
    depth 0 or negative on valid pixels (delta1 counts a miss instead of dividing by 0); gradients
    w.r.t. the rendered depth are finite (the invalid pixels' NaN/inf never reach them)."""
    gt = f32([1.0, 2.0, 0.0, np.inf, np.nan, 4.0])
    pred = f32([1.5, 0.0, 3.0, 2.0, 1.0, -1.0])
    fns = dict(l1=depth_l1, rmse=depth_rmse, abs_rel=abs_rel, sq_rel=sq_rel, delta1=delta1)
    vals, grads = jitted(lambda: ({k: f(pred, gt) for k, f in fns.items()},
                                  {k: jax.grad(lambda p: f(p, gt))(pred) for k, f in fns.items() if k != "delta1"}))
    p, g = up64(pred)[[0, 1, 5]], up64(gt)[[0, 1, 5]]
    ref = dict(l1=np.mean(np.abs(p - g)), rmse=np.sqrt(np.mean((p - g) ** 2)), abs_rel=np.mean(np.abs(p - g) / g),
               sq_rel=np.mean((p - g) ** 2 / g), delta1=np.mean([False, False, False]))
    return Outcome(values=vals, oracle=ref, grads=grads)


@case("sdf_eikonal_zero_gradient_and_sharpness_clip", "rel", "inv_s spans 1e-6 to 1e6 and the eikonal "
      "error reaches 1e4 (|g| = 100), so relative")
def _():
    """The eikonal loss on zero and 1e-25 SDF gradients (|g| has an infinite derivative at 0; safe_norm
    gives 0) and on 100-sized ones, with an empty mask (0/0 mean); NeuS' sharpness exp(10 v) at
    variance +-100 (exp overflows float32) clipped to [1e-6, 1e6] with a finite d inv_s / d v."""
    g = f32([[0.0, 0.0, 0.0], [1e-25, 0.0, 0.0], [0.6, 0.8, 0.0], [100.0, 0.0, 0.0]])
    var = f32([-100.0, -1.0, 0.3, 1.0, 100.0])
    vals, grads = jitted(lambda: (
        dict(eikonal=eikonal_loss(g), masked=eikonal_loss(g, jnp.array([True, True, False, False])),
             inv_s=inv_s_from_variance(var)),
        dict(eikonal=jax.grad(eikonal_loss)(g), empty=jax.grad(lambda x: eikonal_loss(x, jnp.zeros(4, bool)))(g),
             inv_s=jax.vmap(jax.grad(inv_s_from_variance))(var))))
    assert float(eikonal_loss(g, jnp.zeros(4, bool))) == 0.0
    norms = np.linalg.norm(up64(g), axis=-1)
    ref = dict(eikonal=np.mean((norms - 1.0) ** 2), masked=1.0, inv_s=np.clip(np.exp(np.minimum(10 * up64(var), 700.0)), 1e-6, 1e6))
    return Outcome(values=vals, oracle=ref, grads=grads)


# =============================================================================================
# Wavelets (wavelets.py) against PyWavelets
# =============================================================================================


@case("idwt_small_and_odd_sizes", "abs", "coefficients are O(1) and outputs are short sums of them")
def _():
    """Inverse DWT of 1x1, 1x3 and 2x3 coefficient planes with filters far longer than the signal
    (db2, bior4.4: periodic wrap-around many times) and waverec2 of odd planes (3x5, 1x1 input) vs
    PyWavelets; gradients w.r.t. the coefficients finite."""
    rng = np.random.default_rng(11)
    inv = {(w, sh): [rng.normal(size=sh) for _ in range(4)] for w in ("haar", "db2", "bior4.4")
           for sh in ((1, 1), (1, 3), (2, 3))}
    rec = {(w, sh): rng.normal(size=sh) for w in ("haar", "db2", "bior4.4") for sh in ((3, 5), (1, 1))}
    name = lambda kind, w, sh: f"{kind}_{w}_{sh[0]}x{sh[1]}"

    def compute():
        vals, grads = {}, {}
        for (w, sh), c in inv.items():
            coeffs = (f32(c[0]), (f32(c[1]), f32(c[2]), f32(c[3])))
            vals[name("idwt2", w, sh)] = wavelets.idwt2(coeffs, w)
            grads[name("idwt2", w, sh)] = jax.grad(lambda cs: jnp.sum(jnp.sin(wavelets.idwt2(cs, w))))(coeffs)
        for (w, sh), x in rec.items():
            roundtrip = lambda xx: wavelets.waverec2(wavelets.wavedec2(xx, w, level=1), w)
            vals[name("waverec2", w, sh)] = roundtrip(f32(x))
            grads[name("waverec2", w, sh)] = jax.grad(lambda xx: jnp.sum(jnp.sin(roundtrip(xx))))(f32(x))
        return vals, grads

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # level 1 above max_level: boundary effects (pywt warns too)
        vals, grads = jitted(compute)
        oracle = {name("idwt2", w, sh): pywt.idwt2((up64(c[0]), tuple(up64(x) for x in c[1:])), w, mode="periodization")
                  for (w, sh), c in inv.items()}
        oracle.update({name("waverec2", w, sh): pywt.waverec2(pywt.wavedec2(up64(x), w, mode="periodization", level=1),
                                                              w, mode="periodization") for (w, sh), x in rec.items()})
    return Outcome(values=vals, oracle=oracle, grads=grads)


@case("dwt_constant_and_zero_planes", "abs", "a constant c maps to an approximation of c * 2 (orthonormal "
      "filters), details 0: O(1) values")
def _():
    """Forward DWT (and two-level wavedec2) of all-zero and constant planes, even and odd: details
    must vanish to rounding (no spurious energy), the approximation is 2c; gradients finite."""
    planes = dict(zero_4x6=np.zeros((4, 6)), const_5x3=np.full((5, 3), 0.7), const_8x8=np.full((8, 8), -1.3))
    names = ("haar", "db2", "bior4.4")
    deep = np.full((8, 8), 0.25)

    def compute():
        vals, grads = {}, {}
        for w in names:
            for pname, x in planes.items():
                cA, (cH, cV, cD) = wavelets.dwt2(f32(x), w)
                vals[f"{w}_{pname}"] = jnp.stack([cA, cH, cV, cD])
                grads[f"{w}_{pname}"] = jax.grad(lambda xx: jnp.sum(jnp.square(jnp.stack(wavelets.dwt2(xx, w)[1]))))(
                    f32(x))
            got = wavelets.wavedec2(f32(deep), w, level=2)
            vals[f"{w}_wavedec2_approx"] = got[0]
            for i, d in enumerate(got[1:]):
                vals[f"{w}_wavedec2_details{i}"] = jnp.stack(d)
        return vals, grads

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vals, grads = jitted(compute)
        oracle = {}
        for w in names:
            for pname, x in planes.items():
                rA, (rH, rV, rD) = pywt.dwt2(x, w, mode="periodization")
                oracle[f"{w}_{pname}"] = np.stack([rA, rH, rV, rD])
            ref = pywt.wavedec2(deep, w, mode="periodization", level=2)
            oracle[f"{w}_wavedec2_approx"] = ref[0]
            for i, d in enumerate(ref[1:]):
                oracle[f"{w}_wavedec2_details{i}"] = np.stack(d)
    return Outcome(values=vals, oracle=oracle, grads=grads)


# =============================================================================================
# Hash grid (fields/hashgrid.py)
# =============================================================================================


def _np_hash_encode(x, grid: HashGrid, table):
    lo, hi = AABB
    x01 = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    T = grid.table_size
    feats = []
    for level, s in enumerate(grid.scales):
        cells = int(np.floor(np.float32(s) + np.float32(0.5))) + 1
        dense = (cells + 1) ** 3 <= T
        pos = x01 * s + 0.5
        lower = np.floor(pos).astype(np.int64)
        frac = pos - lower
        f = np.zeros((len(x), grid.features_per_level))
        for c in range(8):
            bits = np.array([(c >> k) & 1 for k in range(3)])
            v = lower + bits
            if dense:
                row = v[:, 0] + (cells + 1) * (v[:, 1] + (cells + 1) * v[:, 2])
            else:
                m = 0xFFFFFFFF
                row = ((v[:, 0] & m) ^ ((v[:, 1] * 2654435761) & m) ^ ((v[:, 2] * 805459861) & m)) % T
            wgt = np.prod(np.where(bits == 1, frac, 1.0 - frac), -1)
            f += wgt[:, None] * table[level, row]
        feats.append(f)
    return np.concatenate(feats, -1)


@case("hashgrid_box_corners", "abs", "features are table entries of O(1) interpolated with weights in [0, 1]")
def _():
    """Hash-grid lookups at the 8 box corners (the last vertex of every level: an off-by-one reads out of
    the level), just inside them, far outside (clamped) and at the centre, on a dense and a hashed
    level; gradients w.r.t. the table and the points finite."""
    hg = HashGrid(f32(AABB), key=jax.random.PRNGKey(1), n_levels=3, features_per_level=2, log2_table_size=8,
                  base_resolution=2, max_resolution=16, init_scale=1.0)
    assert any(hg.dense) and not all(hg.dense)
    corners = np.array([[(c >> k) & 1 for k in range(3)] for c in range(8)], np.float64) * 2.0 - 1.0
    x = np.concatenate([corners, corners * (1 - 1e-6), corners * 1e8, np.zeros((1, 3))])
    xj = f32(x)
    feats, g_table, g_x = jitted(lambda: (hg(xj), eqx.filter_grad(lambda h: jnp.sum(jnp.sin(h(xj))))(hg).table,
                                          jax.grad(lambda p: jnp.sum(jnp.sin(hg(p))))(xj)))
    ref = _np_hash_encode(up64(x), hg, np.asarray(hg.table, np.float64))
    return Outcome(values=dict(features=feats), oracle=dict(features=ref), grads=dict(table=g_table, points=g_x))


# =============================================================================================
# The test
# =============================================================================================


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _check_close(name, got, ref, kind):
    got = np.asarray(got, np.float64)
    ref = np.asarray(ref, np.float64)
    assert got.shape == np.broadcast_shapes(got.shape, ref.shape), f"{name}: shape {got.shape} vs oracle {ref.shape}"
    assert np.all(np.isfinite(ref)), f"{name}: the oracle itself is not finite"
    err = np.abs(got - ref)
    scale = {"abs": np.ones_like(ref), "rel": np.abs(ref), "mixed": np.maximum(1.0, np.abs(ref))}[kind]
    bad = err > TOL * scale
    assert not bad.any(), (f"{name}: {int(bad.sum())} entries off by more than {TOL} ({kind}); worst "
                           f"got {got[bad].ravel()[:4]} vs {ref[bad].ravel()[:4]}")


def test_catalogue_is_large_and_named():
    assert len(CATALOGUE) >= 25
    assert len({c.name for c in CATALOGUE}) == len(CATALOGUE)
    assert all(c.hazard and c.why and c.tol in ("abs", "rel", "mixed") for c in CATALOGUE)


@pytest.mark.parametrize("entry", CATALOGUE, ids=lambda c: c.name)
def test_stable(entry: Case):
    out = entry.run()
    assert out.values and out.oracle, "a case must produce values and an oracle"
    assert set(out.oracle) <= set(out.values)
    for k, v in out.values.items():
        arr = np.asarray(v)
        assert arr.dtype != np.float64, f"{k}: the library must be evaluated in float32"
        assert np.all(np.isfinite(arr)), f"{entry.name}: non-finite value in {k}: {arr}"
    for k, ref in out.oracle.items():
        _check_close(f"{entry.name}/{k}", out.values[k], ref, entry.tol)
    if out.no_grad is None:
        assert out.grads, "a differentiable case must check gradients"
    for k, g in out.grads.items():
        for leaf in _leaves(g):
            assert np.all(np.isfinite(leaf)), f"{entry.name}: non-finite gradient in {k}: {leaf}"
