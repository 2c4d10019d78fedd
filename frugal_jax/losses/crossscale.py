"""Loss terms over several scales of one field (FrugalNeRF).

A multi-scale step renders the same rays once per scale and hands the terms

``out = {"scales": (out_s for each scale), "novel": (out_s for each scale)}``

where each ``out_s`` is an ordinary renderer output dict (training rays under
``"scales"``, rays from unseen poses under ``"novel"``). :class:`PerScale` lifts any
single-scale term (photometric, distortion, depth smoothness, ...) to this layout
as a weighted sum over scales; :class:`GeometricAdaptation` is the cross-scale term
of FrugalNeRF's supplement (Eqs. 1-8). Terms that read only ``params`` (TV, grid L1)
work unchanged.

The batch carries what the reprojection needs: ``batch["views"]`` (the training
images, intrinsics and poses) and, per ray, the patch and the camera indices.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .reprojection import (geometric_adaptation_loss, ndc_t_to_z, patch_reprojection_error_views,
                           select_pseudo_depth)
from .terms import as_weight

SOURCES = ("scales", "novel")
#: the depth L_geo compares on NDC scenes: the rendered ray parameter or world z
DEPTHS = ("ray", "metric")


def _scale_weights(w) -> jax.Array:
    return jnp.asarray(w, dtype=jnp.float32)


class PerScale(eqx.Module):
    """``sum_s scale_weights[s] * term(out[source][s], batch, params, key_s)`` (one key per scale).

    Attributes:
        term: a single-scale term (its own weight is ignored; this wrapper's counts).
        weight: the term's weight in the objective.
        scale_weights: (S,) relative weight of each scale (array: a schedule never recompiles).
        source: "scales" (training rays) or "novel" (rays from unseen poses).
    """

    term: eqx.Module
    scale_weights: jax.Array = eqx.field(converter=_scale_weights)
    weight: jax.Array = eqx.field(default_factory=lambda: as_weight(1.0), converter=as_weight)
    source: str = eqx.field(default="scales", static=True)

    def __check_init__(self):
        if self.source not in SOURCES:
            raise ValueError(f"PerScale: source must be one of {SOURCES}, not {self.source!r}")

    def __call__(self, out, batch, params, key=None):
        outs = out[self.source]
        if len(outs) != self.scale_weights.shape[0]:
            raise ValueError(f"PerScale: {len(outs)} scales rendered but {self.scale_weights.shape[0]} weights")
        sub = batch.get("novel", {}) if self.source == "novel" else batch
        keys = [None] * len(outs) if key is None else list(jax.random.split(key, len(outs)))
        return sum(self.scale_weights[s] * self.term(o, sub, params, keys[s]) for s, o in enumerate(outs))


def _errors(depths, batch_rays: dict, views: dict, src_rgb, ndc: bool, near: float):
    """(S, P) patch errors of each scale's (detached) depth for the rays described by ``batch_rays``."""
    d = batch_rays["dst"]
    K, c2w = views["K"], views["c2w"]
    if "src" in batch_rays:  # training rays: the source camera is a training view
        K_src, c2w_src = K[batch_rays["src"]], c2w[batch_rays["src"]]
    else:  # rays from unseen poses carry their own camera
        K_src, c2w_src = batch_rays["K_src"], batch_rays["c2w_src"]

    def one(depth, rgb):
        return patch_reprojection_error_views(rgb, batch_rays["uv"], jax.lax.stop_gradient(depth), K_src, c2w_src,
                                              views["images"], d, K[d], c2w[d], ndc=ndc, near=near)

    return jnp.stack([one(dep, rgb) for dep, rgb in zip(depths, src_rgb)])


class GeometricAdaptation(eqx.Module):
    """FrugalNeRF's cross-scale geometric adaptation (supplement Eqs. 1-8).

    For every training ray, each scale's rendered depth warps the ray's patch
    (``batch["uv"]``, colours ``batch["patch_rgb"]``) into the nearest other
    training view; the RMS colour error per scale selects the pseudo depth (the
    lowest-error scale, accepted when its error is under ``threshold``), and every
    scale's depth is pulled to it with confidence ``exp(-error)`` (squared L2,
    Eq. 8), scale ``s`` weighted by ``scale_weights[s]`` (the code's 1, 1/16, 1/256
    for factors 1, 4, 16, i.e. ``1 / f^2``). The reprojection always uses metric depth. For
    NDC scenes ``depth`` says which depth the loss compares: ``"ray"`` (the rendered NDC ray
    parameter t' in [0, 1], as the code's loss on LLFF) or ``"metric"`` (world z,
    ``near / (1 - t')``, unbounded towards t' = 1: far rays dominate the loss there).

    With ``novel`` the rays of ``out["novel"]`` join: patch size 1, their source
    colour is the finest scale's rendered colour (detached; the code's choice) and
    the destination is the training view nearest to the novel pose.

    Logs: ``accept`` (fraction of rays with an accepted pseudo depth) and ``pick_<s>``
    (fraction of accepted rays whose pseudo depth came from scale ``s``).
    """

    scale_weights: jax.Array = eqx.field(converter=_scale_weights)
    weight: jax.Array = eqx.field(default_factory=lambda: as_weight(0.01), converter=as_weight)
    threshold: float = eqx.field(default=0.9, static=True)
    novel: bool = eqx.field(default=True, static=True)
    ndc: bool = eqx.field(default=False, static=True)
    near: float = eqx.field(default=1.0, static=True)
    depth: str = eqx.field(default="ray", static=True)

    def __check_init__(self):
        if self.depth not in DEPTHS:
            raise ValueError(f"GeometricAdaptation: depth must be one of {DEPTHS}, not {self.depth!r}")

    def __call__(self, out, batch, params, key=None):
        views = batch["views"]
        train = out["scales"]
        depths = [o["depth"] for o in train]
        errors = _errors(depths, batch["patch"], views, [batch["patch"]["rgb"]] * len(train), self.ndc, self.near)
        if self.novel and out.get("novel"):
            novel = out["novel"]
            finest = jax.lax.stop_gradient(novel[0]["rgb"])[:, None, :]
            n_err = _errors([o["depth"] for o in novel], batch["novel"]["patch"], views, [finest] * len(novel),
                            self.ndc, self.near)
            errors = jnp.concatenate([errors, n_err], axis=1)
            depths = [jnp.concatenate([a["depth"], b["depth"]]) for a, b in zip(train, novel)]
        stacked = jnp.stack(depths)
        if self.ndc and self.depth == "metric":
            stacked = ndc_t_to_z(stacked, self.near)
        pseudo = select_pseudo_depth(errors, stacked, self.threshold)
        loss = sum(self.scale_weights[s] * geometric_adaptation_loss(stacked[s:s + 1], pseudo.depth, pseudo.accepted,
                                                                     pseudo.weight)
                   for s in range(stacked.shape[0]))
        accepted = pseudo.accepted.astype(jnp.float32)
        n_acc = jnp.maximum(jnp.sum(accepted), 1.0)
        logs = {"accept": jnp.mean(accepted)}
        logs.update({f"pick_{s}": jnp.sum(accepted * (pseudo.scale == s)) / n_acc for s in range(stacked.shape[0])})
        return loss, logs
