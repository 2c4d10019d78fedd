"""Few-shot regularisers: distortion, occlusion, depth smoothness, depth priors, sample sparsity.

Pure per-ray / per-patch functions first, then the loss terms (``eqx.Module`` with a
``weight`` and ``__call__(out, batch, params, key) -> scalar``) that read the renderer's
output dict (see ``frugal_jax.render.volume.render_rays``) and the batch dict.

Sources (formulas from the papers, code written here):
  - distortion: mip-NeRF 360 (Barron et al. 2022), Eq. 15 and its O(n) form (Eq. 16).
  - occlusion: FreeNeRF (Yang et al. 2023), Sec. 3.2, with its black/white prior.
  - depth smoothness: RegNeRF (Niemeyer et al. 2022), Eq. 4 (squared depth differences on patches).
  - Pearson depth: 1 - Pearson correlation (SparseNeRF / FrugalNeRF's monocular prior,
    scale- and shift-invariant). Only the plain Pearson form is implemented here; FrugalNeRF's
    code-level "relaxed" variant is not reproduced.
  - sparse depth: L1 on disparity at supplied points (DS-NeRF / DDP style supervision).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from ..math import safe_div, safe_sqrt
from .terms import as_weight

# ---------------------------------------------------------------------------------------------
# Distortion (mip-NeRF 360)
# ---------------------------------------------------------------------------------------------


def distortion(weights: Float[ArrayLike, "N"], t_edges: Float[ArrayLike, "N+1"]) -> Float[Array, ""]:
    """mip-NeRF 360 distortion of one ray, in O(N).

    L = sum_{i,j} w_i w_j |m_i - m_j| + 1/3 sum_i w_i^2 (t_{i+1} - t_i),  m_i = (t_i + t_{i+1}) / 2.

    With sorted edges the double sum is 2 sum_i w_i (m_i W_{<i} - S_{<i}), where W_{<i} and
    S_{<i} are exclusive cumulative sums of w and w*m. The value is in the units of the edges:
    pass normalised edges (mip-NeRF 360's s in [0, 1], see ``normalize_edges``) for the paper's
    scale-free loss, or raw distances for the TensoRF-style codes.

    Args:
        weights: (N,) compositing weights (need not sum to 1; zeros are fine).
        t_edges: (N+1,) non-decreasing interval edges; interval i is [t_edges[i], t_edges[i+1]].

    Returns:
        () the loss.
    """
    w = jnp.asarray(weights)
    e = jnp.asarray(t_edges)
    mid = 0.5 * (e[1:] + e[:-1])
    width = e[1:] - e[:-1]
    w_before = jnp.cumsum(w) - w  # exclusive cumulative sums
    wm = w * mid
    wm_before = jnp.cumsum(wm) - wm
    inter = 2.0 * jnp.sum(w * (mid * w_before - wm_before))
    intra = jnp.sum(w * w * width) / 3.0
    return inter + intra


def distortion_quadratic(weights: Float[ArrayLike, "N"], t_edges: Float[ArrayLike, "N+1"]) -> Float[Array, ""]:
    """The O(N^2) definition of ``distortion`` (a reference for tests and small N)."""
    w = jnp.asarray(weights)
    e = jnp.asarray(t_edges)
    mid = 0.5 * (e[1:] + e[:-1])
    inter = jnp.sum(w[:, None] * w[None, :] * jnp.abs(mid[:, None] - mid[None, :]))
    return inter + jnp.sum(w * w * (e[1:] - e[:-1])) / 3.0


def edges_from_samples(t: Float[ArrayLike, "N"]) -> Float[Array, "N+1"]:
    """Interval edges around sample positions: midpoints between neighbours, the first and last
    edges half a neighbouring step beyond the end samples.

    Used when only sample positions are known (the renderer's ``out["t"]``). For a uniform step
    (TensoRF's box marching) this gives exactly the intervals [t_i - step/2, t_i + step/2]. With one
    sample the interval has zero length.

    Args:
        t: (N,) non-decreasing sample distances.

    Returns:
        (N+1,) edges.
    """
    t = jnp.asarray(t)
    if t.shape[-1] < 2:
        return jnp.concatenate([t, t], axis=-1)
    mids = 0.5 * (t[1:] + t[:-1])
    first = t[:1] - 0.5 * (t[1:2] - t[:1])
    last = t[-1:] + 0.5 * (t[-1:] - t[-2:-1])
    return jnp.concatenate([first, mids, last])


def edges_from_deltas(t: Float[ArrayLike, "N"], deltas: Float[ArrayLike, "N"]) -> Float[Array, "N+1"]:
    """Contiguous intervals of lengths ``deltas`` starting half the first delta before ``t[0]``.

    Exact for box marching (uniform step; samples outside the box have delta 0 and so zero-length
    intervals at the end). Note the renderer's deltas are world lengths (scaled by |direction|);
    pass unit directions, or divide, for edges in the units of ``t``.

    Args:
        t: (N,) sample distances. deltas: (N,) interval lengths.

    Returns:
        (N+1,) edges.
    """
    t = jnp.asarray(t)
    d = jnp.asarray(deltas)
    start = t[:1] - 0.5 * d[:1]
    return jnp.concatenate([start, start + jnp.cumsum(d)])


def normalize_edges(t_edges: Float[ArrayLike, "N+1"]) -> Float[Array, "N+1"]:
    """Edges mapped affinely to [0, 1] (first edge 0, last 1); all zeros for a zero-length ray."""
    e = jnp.asarray(t_edges)
    return safe_div(e - e[0], e[-1] - e[0])


# ---------------------------------------------------------------------------------------------
# Occlusion (FreeNeRF)
# ---------------------------------------------------------------------------------------------


def black_white_mask(rgb: Float[ArrayLike, "... 3"], low: float = 0.01, high: float = 0.99) -> Bool[Array, "..."]:
    """FreeNeRF's black/white prior: colours whose channel mean is above ``high`` or below ``low``."""
    m = jnp.mean(jnp.asarray(rgb), axis=-1)
    return (m > high) | (m < low)


def occlusion_penalty(sigma: Float[ArrayLike, "B N"], reg_range: int,
                      white_or_black_mask: Bool[ArrayLike, "B"] | Bool[ArrayLike, "B N"] | None = None,
                      wb_range: int = 20) -> Float[Array, ""]:
    """FreeNeRF occlusion regularisation: penalise density in the first samples of each ray.

    The mask is 1 on the first ``reg_range`` samples of every ray and, where
    ``white_or_black_mask`` is given, also on the first ``wb_range`` samples of the rays (or
    samples) it marks. As in FreeNeRF's code the result is mean(sigma * mask) over all B*N
    entries (not over the masked ones), so weights tuned there carry over.

    Args:
        sigma: (B, N) densities (or (N,) for one ray), samples ordered near to far.
        reg_range: static count of leading samples always penalised (0 disables that part).
        white_or_black_mask: optional (B,) per-ray or (B, N) per-sample bool (see ``black_white_mask``).
        wb_range: static count of leading samples penalised where the mask is set.

    Returns:
        () the loss.
    """
    s = jnp.atleast_2d(jnp.asarray(sigma))
    idx = jnp.arange(s.shape[-1])
    mask = jnp.broadcast_to(idx < reg_range, s.shape)
    if white_or_black_mask is not None:
        wb = jnp.asarray(white_or_black_mask, dtype=bool)
        if wb.ndim == s.ndim - 1:
            wb = wb[..., None]
        mask = mask | (wb & (idx < wb_range))
    return jnp.mean(jnp.where(mask, s, 0.0))


# ---------------------------------------------------------------------------------------------
# Depth smoothness (RegNeRF), depth priors, sample sparsity
# ---------------------------------------------------------------------------------------------


def depth_smoothness(depth_patches: Float[ArrayLike, "P S S"]) -> Float[Array, ""]:
    """RegNeRF's depth smoothness on square patches.

    For each of the (S-1)^2 pixels (i, j) with a right and a lower neighbour,
    (d[i, j] - d[i, j+1])^2 + (d[i, j] - d[i+1, j])^2; the result is the mean over pixels and
    patches (RegNeRF's normalisation), i.e. the per-patch sum divided by (S-1)^2, averaged over P.

    Args:
        depth_patches: (P, S, S) rendered depth, S >= 2.

    Returns:
        () the loss.
    """
    d = jnp.asarray(depth_patches)
    centre = d[:, :-1, :-1]
    right = d[:, :-1, 1:]
    down = d[:, 1:, :-1]
    return jnp.mean(jnp.square(centre - right) + jnp.square(centre - down))


def pearson_correlation(x: Float[ArrayLike, "M"], y: Float[ArrayLike, "M"], eps: float = 1e-16,
                        weights: Float[ArrayLike, "M"] | None = None) -> Float[Array, ""]:
    """Pearson correlation of two flat arrays (weighted moments with ``weights`` >= 0); 0 where
    either has (near) zero variance or the weights are all zero."""
    x = jnp.ravel(jnp.asarray(x))
    y = jnp.ravel(jnp.asarray(y))
    w = jnp.ones_like(x) if weights is None else jnp.ravel(jnp.asarray(weights, x.dtype))
    mean = lambda a: safe_div(jnp.sum(w * a), jnp.sum(w))
    xc = x - mean(x)
    yc = y - mean(y)
    cov = mean(xc * yc)
    den = safe_sqrt(mean(xc * xc) * mean(yc * yc), eps)
    # |cov| <= den, so the gradient (~1/den) stays finite with a den floor of sqrt(eps).
    return safe_div(cov, den, jnp.sqrt(eps))


def pearson_depth_loss_grouped(pred: Float[ArrayLike, "M"], mono: Float[ArrayLike, "M"], group: ArrayLike,
                               n_groups: int) -> Float[Array, ""]:
    """Mean over the groups present of ``1 - Pearson(pred, mono)`` within each group.

    A monocular estimator's scale and shift differ per image, so a batch mixing views is
    scored per view (``group`` = the view index of each ray, in ``[0, n_groups)``).
    """
    group = jnp.asarray(group)
    losses, present = [], []
    for g in range(n_groups):
        w = (group == g).astype(jnp.float32)
        losses.append(1.0 - pearson_correlation(pred, mono, weights=w))
        present.append(jnp.sum(w) > 1)
    losses, present = jnp.stack(losses), jnp.stack(present).astype(jnp.float32)
    return safe_div(jnp.sum(losses * present), jnp.sum(present))


def pearson_depth_loss(pred: Float[ArrayLike, "M"], mono: Float[ArrayLike, "M"]) -> Float[Array, ""]:
    """1 - Pearson correlation between rendered and monocular depth over one patch or batch.

    Invariant to any affine change a * mono + b with a > 0 (monocular depth has unknown scale
    and shift). Constant inputs give correlation 0, so loss 1, with finite gradients. This is
    the plain Pearson form; FrugalNeRF's relaxed code variant is not implemented.

    Args:
        pred, mono: arrays of the same size (flattened).

    Returns:
        () loss in [0, 2].
    """
    return 1.0 - pearson_correlation(pred, mono)


def sparse_depth_loss(pred_depth: Float[ArrayLike, "B"], sparse_depth: Float[ArrayLike, "B"],
                      mask: Bool[ArrayLike, "B"]) -> Float[Array, ""]:
    """L1 on disparity at supplied sparse depth points.

    mean over masked rays of |1/pred - 1/sparse|; non-positive depths have disparity 0 (finite
    gradients) and an empty mask gives 0.

    Args:
        pred_depth: (B,) rendered depth. sparse_depth: (B,) target depth. mask: (B,) which rays have one.

    Returns:
        () the loss.
    """
    pred = jnp.asarray(pred_depth)
    target = jnp.asarray(sparse_depth)
    m = jnp.asarray(mask, dtype=bool)
    disparity = lambda d: safe_div(1.0, jnp.maximum(d, 0.0), 1e-8)  # 0 for d <= 1e-8, as documented
    err = jnp.abs(disparity(pred) - disparity(target))
    return safe_div(jnp.sum(jnp.where(m, err, 0.0)), jnp.sum(m).astype(err.dtype))


def density_l1_samples(sigma: Float[ArrayLike, "..."]) -> Float[Array, ""]:
    """Mean |sigma| over samples (sparsity of the rendered densities)."""
    return jnp.mean(jnp.abs(jnp.asarray(sigma)))


# ---------------------------------------------------------------------------------------------
# Terms
# ---------------------------------------------------------------------------------------------


def _require(d: dict, key: str, where: str, hint: str = ""):
    if key not in d:
        raise KeyError(f"{where} needs {key!r} (has {sorted(d)}){': ' + hint if hint else ''}")
    return d[key]


class Distortion(eqx.Module):
    """mip-NeRF 360 distortion averaged over rays.

    Interval edges come from ``out["t"]`` by ``edges_from_samples`` (midpoints between samples,
    the ends extended by half a step), because the output dict holds sample positions, not
    deltas. With ``normalize`` each ray's edges are mapped to [0, 1] first.
    """

    weight: jax.Array = eqx.field(default_factory=lambda: as_weight(1.0), converter=as_weight)
    normalize: bool = eqx.field(default=False, static=True)

    def __call__(self, out, batch, params, key=None):
        t = _require(out, "t", "Distortion")
        w = _require(out, "weights", "Distortion")

        def one(w_ray, t_ray):
            e = edges_from_samples(t_ray)
            return distortion(w_ray, normalize_edges(e) if self.normalize else e)

        return jnp.mean(jax.vmap(one)(w, t))


class Occlusion(eqx.Module):
    """FreeNeRF occlusion loss on ``out["sigma"]`` (B, N).

    With ``wb_prior`` the rays whose ground-truth colour ``batch["rgb"]`` is black or white
    (channel mean < 0.01 or > 0.99) are penalised on their first ``wb_range`` samples too.
    FreeNeRF tests the colour of each sample; the output dict has no per-sample colour, so the
    per-ray target colour stands in for it.
    """

    weight: jax.Array = eqx.field(default_factory=lambda: as_weight(1.0), converter=as_weight)
    reg_range: int = eqx.field(default=10, static=True)
    wb_prior: bool = eqx.field(default=False, static=True)
    wb_range: int = eqx.field(default=20, static=True)

    def __call__(self, out, batch, params, key=None):
        sigma = _require(out, "sigma", "Occlusion",
                         "FreeNeRF penalises per-sample densities; render with an output that includes sigma (B, N)")
        wb = black_white_mask(_require(batch, "rgb", "Occlusion with wb_prior")) if self.wb_prior else None
        return occlusion_penalty(sigma, self.reg_range, wb, self.wb_range)


class DepthSmoothness(eqx.Module):
    """RegNeRF depth smoothness on ``out[key]`` (B,), read as patches of ``patch_size``^2 rays
    in row-major, patch-major order (B a multiple of patch_size^2)."""

    weight: jax.Array = eqx.field(default_factory=lambda: as_weight(1.0), converter=as_weight)
    patch_size: int = eqx.field(default=8, static=True)
    key: str = eqx.field(default="depth", static=True)

    def __call__(self, out, batch, params, key=None):
        d = _require(out, self.key, "DepthSmoothness")
        s = self.patch_size
        if d.size % (s * s):
            raise ValueError(f"DepthSmoothness: {d.size} depths are not whole {s}x{s} patches")
        return depth_smoothness(d.reshape(-1, s, s))


class PearsonDepth(eqx.Module):
    """1 - Pearson correlation of ``out["depth"]`` with ``batch["mono_depth"]``: over the whole
    batch, per patch of ``patch_size``^2 consecutive rays (averaged) when patch_size is set, or per
    view when ``n_groups`` is set (``batch["mono_group"]`` holds each ray's view index)."""

    weight: jax.Array = eqx.field(default_factory=lambda: as_weight(1.0), converter=as_weight)
    patch_size: int | None = eqx.field(default=None, static=True)
    n_groups: int | None = eqx.field(default=None, static=True)

    def __call__(self, out, batch, params, key=None):
        pred = _require(out, "depth", "PearsonDepth")
        mono = _require(batch, "mono_depth", "PearsonDepth")
        if self.n_groups is not None:
            group = _require(batch, "mono_group", "PearsonDepth with n_groups")
            return pearson_depth_loss_grouped(pred, mono, group, self.n_groups)
        if self.patch_size is None:
            return pearson_depth_loss(pred, mono)
        n = self.patch_size ** 2
        return jnp.mean(jax.vmap(pearson_depth_loss)(pred.reshape(-1, n), mono.reshape(-1, n)))


class SparseDepth(eqx.Module):
    """Disparity L1 against ``batch["sparse_depth"]`` (B,) on ``batch["sparse_mask"]`` (B,)
    (default: where sparse_depth > 0)."""

    weight: jax.Array = eqx.field(default_factory=lambda: as_weight(1.0), converter=as_weight)

    def __call__(self, out, batch, params, key=None):
        target = _require(batch, "sparse_depth", "SparseDepth")
        mask = batch.get("sparse_mask", target > 0)
        return sparse_depth_loss(_require(out, "depth", "SparseDepth"), target, mask)


class SampleDensityL1(eqx.Module):
    """Mean |sigma| over the rendered samples ``out["sigma"]`` (FrugalNeRF's L1 density sparsity
    on samples; the grid-parameter form is ``DensityL1``)."""

    weight: jax.Array = eqx.field(default_factory=lambda: as_weight(1.0), converter=as_weight)

    def __call__(self, out, batch, params, key=None):
        return density_l1_samples(_require(out, "sigma", "SampleDensityL1"))
