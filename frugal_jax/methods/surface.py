"""Surfaces from a few lidar transients: the training run shared by Transientangelo and its baselines.

One run class trains either a NeuS SDF on a hash grid (Transientangelo, Neuralangelo, RegNeRF,
MonoSDF) or a hash-grid density field (TransientNeRF), supervised by the measured transients
(rendered with :func:`frugal_jax.render.transient.render_transient`) or by the time-integrated,
gamma-corrected images. The objective is a dict of pytree terms chosen by the config's weights
(a weight of 0 leaves a term out); :mod:`frugal_jax.methods.transientangelo` holds each method's
defaults. Settings follow Transientangelo's instant-nsr-pl configs (``configs/*-blender*.yaml``):
AdamW (lr 1e-2, variance 1e-3, betas 0.9 / 0.99, eps 1e-15), a linear warm-up from 1 % over 5000
of 250000 steps then exponential decay to 10 %, 16 hash levels from 32 to 2048 of which 4 are
active at the start and one more joins every 5000 steps, NeuS variance 0.3, cosine annealing over
the whole run. Unlike the code (4096 samples per ray with occupancy pruning) rays take
``n_samples`` stratified samples between near and far.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..data.scene import Scene
from ..data.transient_targets import (
    empty_bins,
    finite_difference_normals,
    gamma_image,
    log_matched_depth,
    measured_transients,
    pulse_margin,
    require_transients,
)
from ..fields.nerf2mesh import Nerf2MeshField
from ..fields.sdf import SDFField
from ..losses import DepthSmoothness, evaluate
from ..losses.transient import (
    CoarseHDRTransient,
    Eikonal,
    HDRTransient,
    ImageL1,
    MonoDepth,
    MonoNormal,
    Reflectivity,
    SpaceCarving,
    Sparsity,
    WeightVariance,
)
from ..metrics import mse_to_psnr
from ..render.compositing import alpha_weights, composite, density_alpha
from ..render.neus import render_sdf_rays
from ..render.sampling import ray_jitter, stratified
from ..render.transient import render_transient, time_integrated, weight_histogram
from ..train.presets import with_preset
from ..train.rays import camera_rays
from ..train.sharding import constrain_batch, method_mesh, on_mesh, random_batch
from ..train.state import TrainState, init_state, make_train_step
from ..train.unseen_poses import sphere_cameras

REFERENCE_STEPS = 250000


@dataclasses.dataclass(frozen=True)
class SurfaceConfig:
    """Shared settings of the transient / surface methods (see the module docstring for sources).

    Loss weights: ``w_*``; 0 turns a term off. ``supervision`` is "transient" (HDR transient loss)
    or "image" (L1 on integrated gamma images). ``photons``: mean photons per pixel of the training
    transients (0: clean). ``anneal_steps``: RegNeRF's sample-space annealing (0: off).
    ``sample_in_bins``: rays are sampled only where their path length 2r falls in the measured bins
    (:func:`measured_window`) instead of over the scene's whole [near, far].
    """

    steps: int = REFERENCE_STEPS
    field: str = "sdf"
    supervision: str = "transient"
    batch_rays: int = 512
    n_samples: int = 128
    n_levels: int = 16
    features_per_level: int = 2
    log2_table_size: int = 19
    base_resolution: int = 32
    max_resolution: int = 2048
    start_level: int = 4
    level_update_steps: int = 5000
    init_variance: float = 0.3
    lr: float = 1e-2
    lr_variance: float = 1e-3
    weight_decay: float = 1e-2
    warmup_steps: int = 5000
    w_transient: float = 1.0
    w_coarse_transient: float = 0.0
    coarse_factor: int = 16
    w_reflectivity: float = 3e-3
    w_space_carving: float = 7e-3
    w_weight_variance: float = 1e-3
    w_sparsity: float = 3e-7
    sparsity_scale: float = 100.0
    w_eikonal: float = 1e-5
    w_image: float = 0.0
    w_depth_smoothness: float = 0.0
    w_mono_depth: float = 0.0
    w_mono_normal: float = 0.0
    patch_size: int = 8
    n_patches: int = 4
    unseen_poses: int = 64
    anneal_steps: int = 0
    anneal_start: float = 0.5
    photons: float = 0.0
    background: float = 0.0
    mcubes_resolution: int = 256
    density_threshold: float = 50.0
    density_bias: float = 0.0  # density field only: initial sigma near exp(density_bias) per metre
    sample_in_bins: bool = True
    eval_chunk: int = 2048
    seed: int = 0
    devices: int = 1  # data parallelism: every step's rays split over this many devices (frugal_jax.train.sharding)

    @classmethod
    def defaults_for(cls, scene: Scene) -> "SurfaceConfig":
        return cls()

    @classmethod
    def for_scene(cls, scene: Scene, steps: int | None = None, preset: str = "paper", **overrides):
        """The method's settings with its step-based schedule scaled to ``steps``; ``preset="fast"``
        shrinks the hash grid and sampling for CPU runs (see :meth:`fast_settings`)."""
        base = cls.defaults_for(scene)
        if steps is not None and steps != base.steps:
            f = steps / base.steps
            base = dataclasses.replace(base, steps=steps, warmup_steps=max(1, round(base.warmup_steps * f)),
                                       level_update_steps=max(1, round(base.level_update_steps * f)))
        if "photons" in overrides and "w_reflectivity" not in overrides:  # the fast preset keeps the weight
            overrides = dict(overrides, w_reflectivity=cls.reflectivity_weight(base, overrides["photons"]))
        cfg = with_preset(base, cls, scene, preset, overrides)
        check_config(cfg)
        return cfg

    @classmethod
    def reflectivity_weight(cls, cfg, photons: float) -> float:
        """The reflectivity weight at a photon level (the supplement's low-photon overrides)."""
        return cfg.w_reflectivity

    @classmethod
    def fast_settings(cls, scene: Scene, steps: int) -> dict:
        """CPU settings: 8 hash levels (2^15 entries) up to 4 x the image size, 256 rays of 96
        samples, 2 unseen patches, the level schedule and the learning-rate warm-up both over the
        first 30 % of the run, and the HDR transient loss also on bins pooled 16 at a time
        (weight 1): in a few thousand steps the fine loss alone lets surfaces that start away
        from the measured depth fade instead of move (measured on the built-in scene: 2 views,
        150 steps, test PSNR 12.8 dB without, 19.1 dB with). With a 10 % warm-up Transientangelo's
        surface faded out within 50 steps from 5 views (500 steps: transient IoU 0; 0.50 at 30 %,
        experiments/results/transient)."""
        top = 4 * max(scene.width, scene.height)
        return {"n_levels": 8, "log2_table_size": 15, "base_resolution": 16, "max_resolution": max(top, 32),
                "start_level": 2, "level_update_steps": max(1, round(0.3 * steps / 6)),
                "warmup_steps": max(1, round(0.3 * steps)), "batch_rays": 256, "n_samples": 96, "n_patches": 2,
                "mcubes_resolution": 128, "eval_chunk": 1024, "w_coarse_transient": 1.0}


def check_config(cfg: SurfaceConfig) -> None:
    if cfg.field not in ("sdf", "density"):
        raise ValueError(f"field must be 'sdf' or 'density', got {cfg.field!r}")
    if cfg.supervision not in ("transient", "image"):
        raise ValueError(f"supervision must be 'transient' or 'image', got {cfg.supervision!r}")
    if cfg.field == "density" and (cfg.w_eikonal or cfg.w_sparsity or cfg.w_mono_normal):
        raise ValueError("a density field has no SDF: set w_eikonal, w_sparsity and w_mono_normal to 0")
    if cfg.photons < 0:
        raise ValueError(f"photons must be >= 0 (0: clean), got {cfg.photons}")
    for name in ("batch_rays", "n_samples", "patch_size", "unseen_poses", "steps"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(cfg, name)}")


def measured_window(near: float, far: float, t0: float, n_bins: int, bin_width: float) -> tuple[float, float]:
    """The part of the ray interval [near, far] whose path length 2r lies in the measured bins
    [t0, t0 + n_bins bin_width]. A sample outside it reaches no bin: no transient term sees it, so
    the field could put surfaces there (in front of the gate, on rays that meet nothing) unopposed."""
    first, last = 0.5 * t0, 0.5 * (t0 + n_bins * bin_width)
    lo, hi = max(near, first), min(far, last)
    if not hi > lo:
        raise ValueError(f"the rays' [near, far] = [{near:g}, {far:g}] holds no measured distance: the bins cover "
                         f"[{first:g}, {last:g}] (t0 / 2 to (t0 + n_bins bin_width) / 2)")
    return lo, hi


def build_field(cfg: SurfaceConfig, aabb, key):
    grid = {"n_levels": cfg.n_levels, "log2_table_size": cfg.log2_table_size, "base_resolution": cfg.base_resolution,
            "max_resolution": cfg.max_resolution}
    if cfg.field == "sdf":
        return SDFField(aabb, key=key, features_per_level=cfg.features_per_level, init_variance=cfg.init_variance,
                        **grid)
    return Nerf2MeshField(aabb, key=key, density_bias=cfg.density_bias, **grid)


def build_objective(cfg: SurfaceConfig) -> dict:
    """The terms with non-zero weight."""
    terms = {"transient": (cfg.w_transient if cfg.supervision == "transient" else 0.0, HDRTransient),
             "reflectivity": (cfg.w_reflectivity if cfg.supervision == "transient" else 0.0, Reflectivity),
             "space_carving": (cfg.w_space_carving, SpaceCarving),
             "weight_variance": (cfg.w_weight_variance, WeightVariance),
             "eikonal": (cfg.w_eikonal, Eikonal), "rgb": (cfg.w_image, ImageL1),
             "mono_depth": (cfg.w_mono_depth, MonoDepth), "mono_normal": (cfg.w_mono_normal, MonoNormal)}
    out = {name: cls(weight=w) for name, (w, cls) in terms.items() if w}
    if cfg.w_coarse_transient and cfg.supervision == "transient":
        out["coarse_transient"] = CoarseHDRTransient(weight=cfg.w_coarse_transient, factor=cfg.coarse_factor)
    if cfg.w_sparsity:
        out["sparsity"] = Sparsity(weight=cfg.w_sparsity, scale=cfg.sparsity_scale)
    if cfg.w_depth_smoothness:
        out["depth_smoothness"] = DepthSmoothness(weight=cfg.w_depth_smoothness, patch_size=cfg.patch_size,
                                                  key="patch_depth")
    return out


def build_optimizer(cfg: SurfaceConfig, field) -> optax.GradientTransformation:
    """AdamW with the code's warm-up and decay; the NeuS variance at its own rate, the box frozen."""
    def schedule(lr):
        decay = max(cfg.steps - cfg.warmup_steps, 1)
        return optax.join_schedules([optax.linear_schedule(0.01 * lr, lr, cfg.warmup_steps),
                                     optax.exponential_decay(lr, decay, 0.1)], [cfg.warmup_steps])

    def adamw(lr):
        return optax.adamw(schedule(lr), b1=0.9, b2=0.99, eps=1e-15, weight_decay=cfg.weight_decay)

    labels = jax.tree_util.tree_map(lambda _: "net", eqx.filter(field, eqx.is_array))
    if isinstance(field, SDFField):
        labels = eqx.tree_at(lambda f: f.variance, labels, "variance")
        labels = eqx.tree_at(lambda f: f.grid.aabb, labels, "frozen")
    else:
        labels = eqx.tree_at(lambda f: f.frozen_leaves(), labels, replace_fn=lambda _: "frozen")
    return optax.multi_transform({"net": adamw(cfg.lr), "variance": adamw(cfg.lr_variance),
                                  "frozen": optax.set_to_zero()}, labels)


# ------------------------------------------------------------------------------------- rendering
def render_density_rays(field, origins, directions, near, far, n_samples: int, key, randomize: bool):
    """Stratified volume rendering of a density field; the keys of :func:`render_sdf_rays` it shares."""
    B, N = origins.shape[0], n_samples
    u = ray_jitter(key, B, N, randomize, per_sample=True).astype(origins.dtype)
    t, deltas = jax.vmap(stratified, in_axes=(0, 0, None, 0))(near, far, N, u)
    points = (origins[:, None, :] + t[..., None] * directions[:, None, :]).reshape(-1, 3)
    view = jnp.broadcast_to(directions[:, None, :], (B, N, 3)).reshape(-1, 3)
    sigma = field.density(points).reshape(B, N)
    weights, trans = jax.vmap(alpha_weights)(sigma, deltas)
    alpha = density_alpha(sigma, deltas)
    rgb = field.rgb(points, view).reshape(B, N, 3)
    out = jax.vmap(composite, in_axes=(0, 0, 0, None))(weights, rgb, t, None)
    out.update(weights=weights, alpha=alpha, transmittance=trans, t=t, deltas=deltas, sample_rgb=rgb)
    return out


def annealed_bounds(near, far, step, anneal_steps: int, start: float):
    """RegNeRF's sample-space annealing: [near, far] shrunk about its middle by
    ``p = clip(step / anneal_steps, start, 1)`` (the full range when anneal_steps is 0)."""
    if not anneal_steps:
        return near, far
    p = jnp.clip(step / anneal_steps, start, 1.0)
    mid = 0.5 * (near + far)
    return mid - (mid - near) * p, mid + (far - mid) * p


class Geometry(eqx.Module):
    """Static render settings of a run (hashable, so they are a static argument of the step)."""

    field_kind: str = eqx.field(static=True)
    n_samples: int = eqx.field(static=True)
    n_bins: int = eqx.field(static=True)
    bin_width: float = eqx.field(static=True)
    t0: float = eqx.field(static=True)
    sigma_bins: float | None = eqx.field(static=True)
    near: float = eqx.field(static=True)
    far: float = eqx.field(static=True)


def render_surface(field, geo: Geometry, origins, directions, key, randomize: bool, step, total_steps,
                   levels=None, near=None, far=None):
    """Render rays of either field kind plus their transient and weight histogram (transient units)."""
    B = origins.shape[0]
    near = jnp.full((B,), geo.near, origins.dtype) if near is None else near
    far = jnp.full((B,), geo.far, origins.dtype) if far is None else far
    if geo.field_kind == "sdf":
        ratio = jnp.minimum(step / total_steps, 1.0)
        out = render_sdf_rays(field, origins, directions, near, far, geo.n_samples, key, randomize, ratio,
                              active_levels=levels)
    else:
        out = render_density_rays(field, origins, directions, near, far, geo.n_samples, key, randomize)
    out["transient"] = render_transient(out["t"], out["alpha"], out["transmittance"], out["sample_rgb"], geo.n_bins,
                                        geo.bin_width, geo.t0, geo.sigma_bins)
    out["weight_hist"] = weight_histogram(out["t"], out["weights"], geo.n_bins, geo.bin_width, geo.t0)
    return out


def active_levels(step, cfg_levels: tuple[int, int, int]):
    """Hash levels in use at ``step``: start, plus one every ``update`` steps, up to all."""
    n, start, update = cfg_levels
    return jnp.minimum(n, start + step // update)


class Sizes(eqx.Module):
    """Static sizes and schedules of the step (hashable)."""

    batch_rays: int = eqx.field(static=True)
    patch_size: int = eqx.field(static=True)
    n_patches: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    width: int = eqx.field(static=True)
    total_steps: int = eqx.field(static=True)
    levels: tuple = eqx.field(static=True)
    anneal: tuple = eqx.field(static=True)
    sparse_points: int = eqx.field(static=True)


#: entries of a step's data that are not rows of the ray table (scales, the unseen-pose rays)
STEP_CONSTANTS = ("transient_scale", "image_scale", "patch_origins", "patch_directions")


def _patch_indices(key, sizes: Sizes, n_poses: int):
    """Flat indices (P * k * k,) into the unseen-pose ray table of ``n_patches`` random k x k patches."""
    k_pose, k_y, k_x = jax.random.split(key, 3)
    s, P, H, W = sizes.patch_size, sizes.n_patches, sizes.height, sizes.width
    pose = jax.random.randint(k_pose, (P,), 0, n_poses)
    y0 = jax.random.randint(k_y, (P,), 0, H - s + 1)
    x0 = jax.random.randint(k_x, (P,), 0, W - s + 1)
    r = jnp.arange(s)
    pix = (y0[:, None, None] + r[None, :, None]) * W + x0[:, None, None] + r[None, None, :]
    return (pose[:, None, None] * (H * W) + pix).reshape(-1)


def _image_from_transient(transient, image_scale):
    """Gamma image (B, C) of rendered transients (detached: for logs and evaluation only)."""
    x = jax.lax.stop_gradient(time_integrated(transient)) / image_scale
    return jnp.clip(x, 1e-12, 1.0) ** (1.0 / 2.2)


def surface_loss(params, key, data, objective, geo: Geometry, sizes: Sizes, step, mesh=None):
    """Objective on a random batch of training rays plus unseen-pose patches (both sharded over
    ``mesh``'s devices, if any). Returns (total, logs)."""
    k_idx, k_patch, k_jit, k_sparse = jax.random.split(key, 4)
    B = sizes.batch_rays
    batch = random_batch(k_idx, {k: v for k, v in data.items() if k not in STEP_CONSTANTS}, B, mesh)
    o, d = batch["origins"], batch["directions"]
    if sizes.n_patches:
        pidx = _patch_indices(k_patch, sizes, data["patch_origins"].shape[0] // (sizes.height * sizes.width))
        patch = constrain_batch({"o": data["patch_origins"][pidx], "d": data["patch_directions"][pidx]}, mesh)
        o = jnp.concatenate([o, patch["o"]])
        d = jnp.concatenate([d, patch["d"]])
    n = o.shape[0]
    near, far = annealed_bounds(jnp.full((n,), geo.near), jnp.full((n,), geo.far), step, *sizes.anneal)
    levels = active_levels(step, sizes.levels)
    full = render_surface(params, geo, o, d, k_jit, True, step, sizes.total_steps, levels, near, far)
    out = {k: v[:B] for k, v in full.items()}
    if "gradients" in full:  # the eikonal term sees every sample, patches included
        out["gradients"] = full["gradients"]
    out["transient"] = out["transient"] / data["transient_scale"]
    if sizes.n_patches:
        out["patch"] = {k: full[k][B:] for k in ("weights", "t", "deltas")}
        out["patch_depth"] = full["depth"][B:]
    if sizes.sparse_points:
        lo, hi = params.aabb[0], params.aabb[1]
        x = lo + (hi - lo) * jax.random.uniform(k_sparse, (sizes.sparse_points, 3))
        batch["sparse_sdf"] = params.sdf(x, levels)
    total, values = evaluate(objective, out, batch, params, key)
    image = out["rgb"] if geo.field_kind == "sdf" and "rgb" in objective else _image_from_transient(
        out["transient"] * data["transient_scale"], data["image_scale"])
    mse = jnp.mean(jnp.square(jax.lax.stop_gradient(image) - batch["rgb"]))
    evals = float(n * geo.n_samples)
    logs = dict(values, psnr=mse_to_psnr(mse), density_overflow=0.0, color_overflow=0.0, density_evals=evals,
                color_evals=evals, active_levels=levels.astype(jnp.float32))
    return total, logs


@eqx.filter_jit
def _render_chunk(field, geo: Geometry, o, d, levels, image_scale, image_from_transient: bool):
    out = render_surface(field, geo, o, d, jax.random.PRNGKey(0), False, 1, 1, levels)
    rgb = _image_from_transient(out["transient"], image_scale) if image_from_transient else out["rgb"]
    return {"rgb": rgb, "depth": out["depth"], "opacity": out["opacity"], "transient": out["transient"]}


class SurfaceRun:
    """A run of a transient / surface method, following train/loop.py's protocol."""

    name = "surface"
    mesh_kind = "sdf"

    def __init__(self, cfg: SurfaceConfig, scene: Scene):
        clean = require_transients(scene)
        self.cfg, self.clean_transients = cfg, clean
        self.mesh_kind = "sdf" if cfg.field == "sdf" else "density"
        train = np.asarray(scene.train_ids)
        measured = measured_transients(clean[train], cfg.photons, cfg.seed, cfg.background)
        integrated = measured.sum(axis=3)
        self.transient_scale = float(measured.max()) or 1.0
        self.image_scale = float(integrated.max()) or 1.0
        images = gamma_image(clean.sum(axis=3), self.image_scale)
        images[train] = gamma_image(integrated, self.image_scale)
        self.scene = dataclasses.replace(scene, images=images.astype(np.float32))
        meta = scene.meta
        sigma = meta.get("sigma_bins") or None
        n_bins, bin_width, t0 = int(meta["n_bins"]), float(meta["bin_width"]), float(meta.get("t0", 0.0))
        near, far = float(scene.near), float(scene.far)
        if cfg.sample_in_bins:
            near, far = measured_window(near, far, t0, n_bins, bin_width)
        self.geo = Geometry(cfg.field, cfg.n_samples, n_bins, bin_width, t0, sigma, near, far)
        data = self._training_data(measured, integrated, train, sigma)
        self.rays = {k: v for k, v in data.items() if k not in STEP_CONSTANTS}  # one row per training ray
        self.constants = {k: data[k] for k in STEP_CONSTANTS if k in data}
        self.objective = build_objective(cfg)
        uses_patches = any(k in self.objective for k in ("weight_variance", "depth_smoothness"))
        self.sizes = Sizes(cfg.batch_rays, cfg.patch_size, cfg.n_patches if uses_patches else 0, scene.height,
                           scene.width, cfg.steps, (cfg.n_levels, min(cfg.start_level, cfg.n_levels),
                                                    cfg.level_update_steps),
                           (cfg.anneal_steps, cfg.anneal_start), cfg.batch_rays if "sparsity" in self.objective else 0)
        if self.sizes.n_patches:
            self.constants.update(self._unseen_rays(train))
        self.mesh = method_mesh(cfg.devices, **self.ray_batches())
        self.rays, self.constants = on_mesh((self.rays, self.constants), self.mesh)
        key = jax.random.PRNGKey(cfg.seed)
        k_field, k_state = jax.random.split(key)
        field = build_field(cfg, np.asarray(scene.bbox, np.float32), k_field)
        self.optimizer = build_optimizer(cfg, field)
        self.state = init_state(field, self.optimizer, k_state)
        self._train_step = make_train_step(surface_loss, self.optimizer)

    # -- data -------------------------------------------------------------------------------------
    def _view_rays(self, K, c2w):
        return camera_rays(K, c2w, self.scene.height, self.scene.width)

    def _training_data(self, measured, integrated, train, sigma) -> dict:
        scene, cfg = self.scene, self.cfg
        T, C = measured.shape[-2:]
        o, d = zip(*(self._view_rays(scene.intrinsics[v], scene.c2w[v]) for v in train))
        data = {"origins": np.concatenate(o), "directions": np.concatenate(d),
                "rgb": scene.images[train].reshape(-1, 3),
                "transient": measured.reshape(-1, T, C) / self.transient_scale,
                "active": integrated.sum(axis=-1).reshape(-1) > 0,
                "empty": empty_bins(measured, pulse_margin(sigma)).reshape(-1, T).astype(np.float32),
                "transient_scale": np.float32(self.transient_scale), "image_scale": np.float32(self.image_scale)}
        if cfg.w_mono_depth or cfg.w_mono_normal:
            data.update(self._mono_priors(measured, data["origins"], data["directions"], sigma))
        return {k: jnp.asarray(v) for k, v in data.items()}

    def _mono_priors(self, measured, origins, directions, sigma) -> dict:
        """MonoSDF-M's priors from the transients: log-matched-filter depth, finite-difference normals."""
        meta, (H, W) = self.scene.meta, (self.scene.height, self.scene.width)
        depth, mask = log_matched_depth(measured, float(meta.get("t0", 0.0)), float(meta["bin_width"]), sigma)
        o = origins.reshape(-1, H, W, 3)
        d = directions.reshape(-1, H, W, 3)
        normals, masks = zip(*(finite_difference_normals(o[i] + depth[i][..., None] * d[i], mask[i], d[i])
                               for i in range(depth.shape[0])))
        return {"mono_depth": depth.reshape(-1), "mono_normal": np.stack(normals).reshape(-1, 3),
                "mono_mask": np.stack(masks).reshape(-1)}

    def _unseen_rays(self, train) -> dict:
        poses = sphere_cameras(self.scene.c2w[train], self.cfg.unseen_poses, self.cfg.seed)
        K = self.scene.intrinsics[train[0]]
        o, d = zip(*(self._view_rays(K, c2w) for c2w in poses))
        return {"patch_origins": jnp.asarray(np.concatenate(o)), "patch_directions": jnp.asarray(np.concatenate(d))}

    # -- training ---------------------------------------------------------------------------------
    @property
    def step(self) -> int:
        return int(self.state.step)

    def ray_batches(self) -> dict:
        """Name -> size of each batch of rays a step samples (each is split over ``cfg.devices``)."""
        s = self.sizes
        return {"batch_rays": s.batch_rays, **({"patch_rays": s.n_patches * s.patch_size ** 2} if s.n_patches else {})}

    def step_objective(self) -> dict:
        """The objective the next step evaluates."""
        return self.objective

    def train_step(self) -> dict:
        self.state = on_mesh(self.state, self.mesh)
        data = {**self.rays, **self.constants}
        self.state, logs = self._train_step(self.state, data, self.step_objective(), self.geo, self.sizes,
                                            jnp.asarray(self.step, jnp.float32), self.mesh)
        return {k: float(v) for k, v in logs.items()}

    @property
    def curve_extras(self):
        return ("active_levels",)

    # -- rendering --------------------------------------------------------------------------------
    def _levels(self):
        return active_levels(jnp.asarray(self.step, jnp.float32), self.sizes.levels)

    def ray_renderer(self):
        """The run's renderer as a differentiable ``(params, origins, directions) -> outputs`` (no jitter;
        the hash levels active at the current step; ``transient`` in physical units)."""
        geo, step, total, levels = self.geo, jnp.asarray(self.step, jnp.float32), self.sizes.total_steps, self._levels()
        return lambda params, o, d: render_surface(params, geo, o, d, jax.random.PRNGKey(0), False, step, total, levels)

    def render_rays(self, o, d, field=None) -> dict:
        """Render (M, 3) rays in chunks: gamma image, depth, opacity, transient (physical units)."""
        field = self.state.params if field is None else field
        n, chunk, parts = o.shape[0], self.cfg.eval_chunk, []
        from_transient = self.cfg.supervision == "transient"
        for i in range(0, n, chunk):
            oc, dc = o[i:i + chunk], d[i:i + chunk]
            pad = chunk - oc.shape[0]
            if pad:  # one compiled shape for every chunk
                oc, dc = np.concatenate([oc, np.repeat(oc[-1:], pad, 0)]), np.concatenate([dc, np.repeat(dc[-1:], pad, 0)])
            out = _render_chunk(field, self.geo, jnp.asarray(oc), jnp.asarray(dc), self._levels(),
                                self.image_scale, from_transient)
            parts.append({k: np.asarray(v)[:chunk - pad] for k, v in out.items()})
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def render_view(self, view: int | None = None, c2w=None, K=None) -> dict:
        scene = self.scene
        if view is not None:
            K, c2w = scene.intrinsics[view], scene.c2w[view]
        o, d = self._view_rays(K, c2w)
        out = self.render_rays(o, d)
        H, W = scene.height, scene.width
        evals = float(o.shape[0] * self.geo.n_samples)
        return {"rgb": out["rgb"].reshape(H, W, 3), "depth": out["depth"].reshape(H, W),
                "opacity": out["opacity"].reshape(H, W), "transient": out["transient"].reshape(H, W, -1, 3),
                "density_evals": evals, "color_evals": evals}

    def flops_per_pixel(self) -> float:
        from ..metrics.flops import cost_of
        n = self.cfg.eval_chunk
        o, d = self.rays["origins"][:n], self.rays["directions"][:n]
        fn = lambda f, o, d: _render_chunk(f, self.geo, o, d, self._levels(), self.image_scale,  # noqa: E731
                                           self.cfg.supervision == "transient")["rgb"]
        return cost_of(fn, self.state.params, o, d)["flops"] / o.shape[0]

    # -- outputs ----------------------------------------------------------------------------------
    def mesh_function(self):
        """(P, 3) -> SDF (or density) of the trained field, for marching cubes."""
        field, levels = self.state.params, self._levels()
        if self.cfg.field == "sdf":
            return eqx.filter_jit(lambda x: field.sdf(jnp.asarray(x, jnp.float32), levels))
        return eqx.filter_jit(lambda x: field.density(jnp.asarray(x, jnp.float32)))

    def extra_metrics(self, rundir, views) -> dict:
        """Transient IoU of the test views, ``mesh.ply`` and its Chamfer distance to the GT mesh, plots."""
        from .surface_outputs import surface_outputs
        return surface_outputs(self, rundir, views)

    # -- checkpoints ------------------------------------------------------------------------------
    def checkpoint_meta(self) -> dict:
        return {}

    def checkpoint_tree(self):
        return {"state": self.state}

    def like_tree(self, meta: dict):
        return {"state": self.state}

    def restore(self, tree, meta: dict):
        s = tree["state"]
        self.state = TrainState(s.params, s.opt_state, s.step, s.key)
