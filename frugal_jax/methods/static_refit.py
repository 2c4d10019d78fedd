"""The static part of a dynamic plane field, refitted to the training rays its moving content leaves alone.

The masked split (:mod:`frugal_jax.fields.moving`) removes the voxels of the moving content from the
temporal median of the planes. What it cannot fix is the still content those planes hold: the
product of space and space-time planes fits a slab under a spinning box only at the times the
box leaves it, and the median over time mixes the box into it.

The refit asks the training images instead. In the full field at a ray's capture time, the
compositing weight a ray puts inside the moving voxels (:func:`weight_in_voxels`) says whether the
moving content shows along it. A ray with almost none (``max_weight``) sees only still content, so a
static field must reproduce its colour. The full field blurs its moving content over time, so the
test also drops rays that show only still content. Where the rays are whole training images
(:class:`~.view_agreement.ImageRays`), :func:`still_rays` keeps such a ray again when its colour
agrees with the other images that see the point where the static field's ray ends
(:func:`~.view_agreement.agreeing_rays`). A pixel on the outline of moving content mixes it with what
lies behind, and the full field's outline is off by a pixel or so: the weight test keeps some such
rays (100 to 300 of the 205k training rays on the built-in scene, most on the slab where the spinning
box stands). The optional disagreement test (:func:`disagreeing_edges`) drops the kept rays next to a
dropped one whose colour disagrees with the other images that see where the full field's ray ends;
the optional outline test (:func:`outline_mismatch`) those whose colour the full field does not
reproduce. The residual round (:func:`residual_round`, one by default) asks a first refit instead, which cannot
render moving content: it drops the kept rays next to a dropped one whose colour it misses, and keeps
again the dropped rays whose colour it reproduces. Starting from
the masked median field, :func:`refit_static` trains the space planes and the decoder on the kept
rays, with the moving voxels kept empty and the space-time planes fixed (constant in time, so the result stays static).
The rays through the moving voxels at the times the content is elsewhere are among them: they
supervise what lies behind it.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from ..fields.moving import MaskedDensity, VoxelWeight
from ..fields.planes import PlaneField, time_plane_ids
from ..losses.planes import total_plane_tv
from ..render.images import grown_budgets, render_image_rays
from ..render.occupancy import OccupancyGrid
from ..render.volume import RenderSettings, render_counts, render_rays
from ..train.sharding import random_batch
from ..train.state import init_state, make_train_step
from .view_agreement import ImageRays, agreeing_rays, median_mismatch

#: Refit defaults: steps, Adam's learning rate (cosine decay to 0), and the largest weight a kept ray
#: may put inside the moving voxels.
REFIT_STEPS, REFIT_LR, REFIT_MAX_WEIGHT = 1500, 1e-2, 0.05
#: A dropped ray agreeing with the other views is kept again: largest colour MSE to their median, how
#: far (in spacings of the moving voxels' grid) a view's ray may end from the point, and rounds.
AGREE_MSE, AGREE_TOL, AGREE_ROUNDS = 1e-3, 2.0, 2
#: The residual round (:func:`residual_round`): the colour MSE of a first refit above which a kept ray next to
#: a dropped one is dropped, and the one within which a dropped ray is kept again.
RESIDUAL_DROP, RESIDUAL_ADMIT = 1e-3, 1e-4


def weight_in_voxels(field, grid: OccupancyGrid | None, rays: dict, settings: RenderSettings, voxels: OccupancyGrid,
                     chunk: int) -> dict:
    """``field`` rendered along ``rays`` (origins, directions and capture times, M each) at the rays' times:
    dict of ``weight`` (M,), the compositing weight each ray puts in the occupied voxels of ``voxels``,
    and the ``depth`` (M,, expected distance of termination) and ``opacity`` (M,) of ``field``'s render."""
    black = dataclasses.replace(settings, background=None)
    out = render_image_rays(VoxelWeight(field, voxels), grid, np.asarray(rays["origins"]),
                            np.asarray(rays["directions"]), black, chunk, np.asarray(rays["times"]))
    return {"weight": out["rgb"][:, 0], "depth": out["depth"], "opacity": out["opacity"]}


def still_rays(full, static: MaskedDensity, grid: OccupancyGrid | None, rays: dict, settings: RenderSettings,
               chunk: int, *, max_weight: float = REFIT_MAX_WEIGHT, layout: ImageRays | None = None,
               agree_mse: float | None = AGREE_MSE, agree_tol: float = AGREE_TOL,
               agree_rounds: int = AGREE_ROUNDS, disagree_mse: float | None = None,
               outline_mse: float | None = None) -> np.ndarray:
    """(M,) bool: the ``rays`` (origins, directions, rgb, times) that see only still content (module docs).

    The weight test keeps the rays that put at most ``max_weight`` of their weight in ``static.removed``
    when ``full`` is rendered at their times. Given the ``layout`` of the rays (whole training images),
    a dropped ray is kept again where its colour agrees within ``agree_mse`` with the other images that
    see the point at which ``static``'s ray ends (:func:`.view_agreement.agreeing_rays`, ``agree_tol``
    in spacings of the removed voxels' grid), the views being the kept rays that end in ``full``. Each
    of ``agree_rounds`` rounds judges every dropped ray again, with the rays kept by the last round
    among the views. ``agree_mse=None`` turns the agreement off. Then, with ``disagree_mse``, the
    disagreement test (:func:`disagreeing_edges`, ``agree_tol`` again) drops the kept rays next to a
    dropped one whose colour is more than that MSE from the other views'; with ``outline_mse``, the
    outline test (:func:`outline_mismatch`) those whose colour ``full`` does not reproduce within it."""
    if agree_rounds < 1:
        raise ValueError(f"agree_rounds must be at least 1, got {agree_rounds}")
    if layout is not None and len(rays["rgb"]) != layout.n_rays:
        raise ValueError(f"the layout describes {layout.n_rays} rays, the ray table has {len(rays['rgb'])}")
    full_out = weight_in_voxels(full, grid, rays, settings, static.removed, chunk)
    keep = full_out["weight"] <= max_weight
    if layout is None or keep.all():
        return keep
    if agree_mse is not None:
        keep = agreed_again(keep, full_out, static, grid, rays, settings, chunk, layout, agree_mse, agree_tol,
                            agree_rounds)
    if disagree_mse is not None:
        keep &= ~disagreeing_edges(keep, full_out, rays, layout, agree_tol * removed_spacing(static), disagree_mse)
    if outline_mse is not None:
        keep &= ~outline_mismatch(full, grid, rays, settings, chunk, keep, layout, outline_mse)
    return keep


def agreed_again(weighed, full_out: dict, static: MaskedDensity, grid, rays: dict, settings: RenderSettings,
                 chunk: int, layout: ImageRays, agree_mse: float, agree_tol: float, agree_rounds: int) -> np.ndarray:
    """``weighed`` (the weight test's verdict, (M,) bool) with the dropped rays that agree with the other views
    kept again (:func:`still_rays`' agreement; ``full_out``: :func:`weight_in_voxels` of the full field)."""
    dropped = np.flatnonzero(~weighed)
    o, d = (np.asarray(rays[k])[dropped] for k in ("origins", "directions"))
    out = render_image_rays(static, grid, o, d, settings, chunk, np.asarray(rays["times"])[dropped])
    ends = out["opacity"] > 0.5
    candidates, points = dropped[ends], o[ends] + d[ends] * out["depth"][ends, None]
    spacing = removed_spacing(static)
    keep = weighed
    for _ in range(agree_rounds):
        agree = agreeing_rays(candidates, points, layout, keep & (full_out["opacity"] > 0.5), full_out["depth"],
                              np.asarray(rays["rgb"]), tol=agree_tol * spacing, max_mse=agree_mse)
        keep = weighed.copy()
        keep[candidates[agree]] = True
    return keep


def removed_spacing(static: MaskedDensity) -> float:
    """The spacing of the grid of ``static``'s removed voxels (its box's largest side over N - 1)."""
    box = np.asarray(static.removed.aabb)
    return float((box[1] - box[0]).max()) / (static.removed.mask.shape[0] - 1)


def disagreeing_edges(keep, full_out: dict, rays: dict, layout: ImageRays, tol: float, max_mse: float) -> np.ndarray:
    """(M,) bool: the ``keep`` rays next to a dropped one in their image (:meth:`.ImageRays.next_to`) whose
    colour is more than ``max_mse`` (mean squared over the channels) from the median of at least two other
    images that see the point where the full field's ray ends (``full_out``: :func:`weight_in_voxels`;
    :func:`~.view_agreement.median_mismatch`, the views being the kept rays that end in the full field,
    within ``tol`` of the point).

    A pixel on the outline of moving content can show some of it while the full field puts no weight in the
    moving voxels along its ray: the other images see only what lies behind at that point."""
    ends = full_out["opacity"] > 0.5
    edge = np.flatnonzero(keep & ends & layout.next_to(~keep))
    drop = np.zeros(len(keep), bool)
    if len(edge):
        o, d = (np.asarray(rays[k])[edge] for k in ("origins", "directions"))
        points = o + d * full_out["depth"][edge, None]
        mse = median_mismatch(edge, points, layout, keep & ends, full_out["depth"], np.asarray(rays["rgb"]), tol=tol)
        drop[edge[np.nan_to_num(mse, nan=-np.inf) > max_mse]] = True
    return drop


def outline_mismatch(full, grid, rays: dict, settings: RenderSettings, chunk: int, keep, layout: ImageRays,
                     max_mse: float) -> np.ndarray:
    """(M,) bool: the ``keep`` rays next to a dropped one in their image (:meth:`.ImageRays.next_to`) whose colour
    ``full``, rendered at their times, misses by more than ``max_mse`` (mean squared over the channels).

    At the outline of moving content a pixel mixes it with what lies behind, and the full field's outline is
    off by a pixel or so: such a ray can put no weight in the moving voxels and still show some of the moving
    content. The full field, which renders no moving content along it, then misses its colour."""
    edge = np.flatnonzero(keep & layout.next_to(~keep))
    mismatch = np.zeros(len(keep), bool)
    mismatch[edge] = colour_mse(full, grid, rays, settings, chunk, edge) > max_mse
    return mismatch


def colour_mse(field, grid, rays: dict, settings: RenderSettings, chunk: int, index: np.ndarray) -> np.ndarray:
    """(len(index),) the colour MSE (mean squared over the channels, colours clipped to [0, 1]) of ``field``
    rendered along the rays ``index`` of ``rays`` at their times."""
    if not len(index):
        return np.zeros(0, np.float32)
    o, d, t, rgb = (np.asarray(rays[k])[index] for k in ("origins", "directions", "times", "rgb"))
    out = render_image_rays(field, grid, o, d, settings, chunk, t)
    return np.mean((np.clip(out["rgb"], 0.0, 1.0) - rgb) ** 2, axis=-1)


def residual_round(keep, refitted, grid: OccupancyGrid | None, rays: dict, settings: RenderSettings, chunk: int,
                   layout: ImageRays, *, drop_mse: float | None = RESIDUAL_DROP,
                   admit_mse: float | None = RESIDUAL_ADMIT) -> np.ndarray:
    """(M,) bool: ``keep`` (one per ray of ``rays``, whole training images of ``layout``) revised by the colour
    MSE (:func:`colour_mse`) of ``refitted``, the static field refitted on ``keep``: the kept rays next to a
    dropped one that it misses by more than ``drop_mse`` are dropped (:func:`outline_mismatch` of the refit),
    and the dropped rays it reproduces within ``admit_mse`` are kept again. ``None`` turns either half off.

    The refitted field holds no moving content: where a kept ray at the outline of moving content shows some
    of it, the field renders what lies behind and misses the ray's colour. A still ray the weight test drops
    beside the moving content shows what the other images taught the field there, and the field reproduces
    it. Inside the still content away from the outline, a miss is the field's own error: those rays stay."""
    keep = np.asarray(keep, bool)
    if keep.shape != (layout.n_rays,) or len(rays["rgb"]) != layout.n_rays:
        raise ValueError(f"the layout describes {layout.n_rays} rays, got {keep.shape[0]} verdicts and "
                         f"{len(rays['rgb'])} rays")
    revised = keep.copy()
    if drop_mse is not None:
        revised &= ~outline_mismatch(refitted, grid, rays, settings, chunk, keep, layout, drop_mse)
    if admit_mse is not None:
        dropped = np.flatnonzero(~keep)
        revised[dropped[colour_mse(refitted, grid, rays, settings, chunk, dropped) <= admit_mse]] = True
    return revised


def space_labels(field: MaskedDensity):
    """Optimiser labels of a masked plane field: 'train' for its space planes and decoder, 'frozen' for
    the space-time planes, the box and the removed voxels."""
    planes = field.field
    labels = jax.tree_util.tree_map(lambda _: "frozen", eqx.filter(field, eqx.is_array))
    moving = set(time_plane_ids(planes.axes))
    for s, scale in enumerate(planes.planes):
        for i in range(len(scale)):
            if i not in moving:
                labels = eqx.tree_at(lambda f, s=s, i=i: f.field.planes[s][i], labels, "train")
    decoder = jax.tree_util.tree_map(lambda _: "train", eqx.filter(planes.decoder, eqx.is_array))
    return eqx.tree_at(lambda f: f.field.decoder, labels, decoder)


def refit_loss(params: MaskedDensity, key, grid, rays: dict, settings: RenderSettings, batch_rays: int,
               plane_tv: float):
    """Photometric MSE on a random batch of ``rays`` plus plane TV on the static planes. Returns (total, logs)."""
    k_idx, k_jit = jax.random.split(key)
    batch = random_batch(k_idx, rays, batch_rays)
    out = render_rays(params, grid, batch["origins"], batch["directions"], k_jit, settings, randomize=True,
                      times=batch["times"])
    mse = jnp.mean(jnp.square(out["rgb"] - batch["rgb"]))
    return mse + plane_tv * total_plane_tv(params.field), {"rgb": mse, **render_counts(out)}


def refit_static(static: PlaneField, full, removed, grid: OccupancyGrid | None, rays: dict, settings: RenderSettings,
                 *, batch_rays: int, plane_tv: float, chunk: int, steps: int = REFIT_STEPS, lr: float = REFIT_LR,
                 max_weight: float = REFIT_MAX_WEIGHT, keep=None, budget_margin: float = 1.3, seed: int = 0,
                 progress: bool = True) -> tuple[MaskedDensity, dict]:
    """``static`` (a plane field constant in time, e.g. the temporal median of ``full``'s planes) without the
    (N, N, N) bool voxels ``removed``, its space planes and decoder trained for ``steps`` on the ``rays``
    (origins, directions, rgb, times) that ``keep`` selects ((M,) bool, one per ray: :func:`still_rays` of
    whole training images, or masks of the moving content from elsewhere); without ``keep``, on those the
    weight test keeps (:func:`still_rays` with ``max_weight`` and no layout; ``full`` is unused otherwise).

    Returns the refitted :class:`~frugal_jax.fields.moving.MaskedDensity` and a dict with ``kept_rays``
    (the share of rays trained on) and ``rgb`` (the MSE of the last step's batch)."""
    if steps < 1:
        raise ValueError(f"the refit needs at least one step, got {steps}")
    if static.dynamic and any(float(jnp.ptp(s[i], axis=1).max()) > 0 for s in static.planes
                              for i in time_plane_ids(static.axes)):
        raise ValueError("refit_static starts from a static part: its space-time planes must be constant in time")
    masked = MaskedDensity.from_voxels(static, removed)
    if keep is None:
        keep = still_rays(full, masked, grid, rays, settings, chunk, max_weight=max_weight)
        if not keep.any():
            raise ValueError(f"no training ray puts at most {max_weight} of its weight outside the moving content")
    else:
        keep = np.asarray(keep)
        if keep.dtype != bool or keep.shape != (len(rays["rgb"]),):
            raise ValueError(f"keep must be one bool per ray, ({len(rays['rgb'])},), got {keep.dtype} {keep.shape}")
        if not keep.any():
            raise ValueError("keep selects no training ray")
    kept = {k: jnp.asarray(np.asarray(rays[k])[keep]) for k in ("origins", "directions", "rgb", "times")}
    optimizer = optax.multi_transform({"train": optax.adam(optax.cosine_decay_schedule(lr, steps)),
                                       "frozen": optax.set_to_zero()}, space_labels(masked))
    state = init_state(masked, optimizer, jax.random.PRNGKey(seed))
    step = make_train_step(refit_loss, optimizer)
    budgets = (settings.density_budget, settings.color_budget)
    tv = jnp.asarray(plane_tv, jnp.float32)  # an array, not a static float: one compiled step serves every weight
    logs = {}
    for _ in tqdm(range(steps), disable=not progress, desc="static refit", dynamic_ncols=True):
        s = dataclasses.replace(settings, density_budget=budgets[0], color_budget=budgets[1])
        state, logs = step(state, grid, kept, s, batch_rays, tv)
        logs = {k: float(v) for k, v in logs.items()}
        budgets = grown_budgets(logs, batch_rays, budget_margin, *budgets)
    return state.params, {"kept_rays": float(keep.mean()), "rgb": logs["rgb"]}
