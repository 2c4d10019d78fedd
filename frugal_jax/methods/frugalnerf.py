"""FrugalNeRF (Lin et al., CVPR 2025): few-shot radiance fields on multi-scale shared voxels.

One TensoRF VM field is rendered at several scales (strided views of the same
planes and lines, :mod:`frugal_jax.fields.multiscale`, factors 1, 4, 16; 1, 2, 4 with the fast
preset's 8x smaller grid) with a per-scale sample step. Every step renders a batch of training rays and a batch of
2x2 patches from unseen poses at every scale, and the objective combines

* per-scale photometric MSE (the coarse scales' weight decays with the learning rate),
* cross-scale geometric adaptation (:class:`~frugal_jax.losses.crossscale.GeometricAdaptation`):
  the scale whose depth best reprojects each training patch into the nearest other
  training view gives a pseudo depth that supervises every scale,
* TensoRF's TV and L1 on the shared grid, the distortion loss (its weight grows as the
  learning rate decays), depth smoothness on the unseen patches, and optionally
  FreeNeRF's occlusion loss.

The defaults per kind of scene are the FrugalNeRF code's configs as we read them
(LLFF 2-view for forward-facing NDC scenes, DTU 2-view for object scenes, RealEstate-10K
for ``re10k`` scenes). :class:`FrugalNeRFRun` reuses TensoRF's grid growth, alpha mask
and budgets and swaps the loss.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import cameras
from ..data.scene import Scene
from ..fields.multiscale import MODES, multiscale_fields, scale_step, scale_view
from ..io import write_exr, write_png
from ..losses import DepthSmoothness, Distortion, Occlusion, PearsonDepth, Photometric, evaluate
from ..losses.grid import vm_regularisers
from ..losses.crossscale import DEPTHS, GeometricAdaptation, PerScale
from ..losses.reprojection import nearest_views, patch_offsets, sample_image
from ..metrics import mse_to_psnr
from ..render.images import as_images, render_image_rays
from ..render.volume import RenderSettings, render_rays
from ..train.presets import fast_preset
from ..train.rays import NDC_NEAR, camera_rays, view_rays
from ..train.sharding import constrain_batch, on_mesh
from .tensorf import TensoRFConfig, TensoRFRun


#: ``--preset fast``'s scale factors (see :meth:`FrugalNeRFConfig.fast_settings`)
FAST_SCALE_FACTORS = (1, 2, 4)


@dataclasses.dataclass(frozen=True)
class FrugalNeRFConfig(TensoRFConfig):
    """TensoRF's settings plus FrugalNeRF's; defaults are the code's DTU 2-view config.

    Attributes (beyond :class:`TensoRFConfig`):
        scale_factors: voxel downsampling factor of each scale (1 = the shared full grid).
        downsample: "nearest" (strided views, the paper's) or "bilinear".
        patch_size: side of the training patch warped by geometric adaptation (odd).
        geo_weight, geo_threshold: L_geo's weight and the pseudo-depth acceptance threshold
            on the RMS patch error; geo_weight 0 is the ablation without geometric adaptation.
        geo_novel: unseen-pose rays join geometric adaptation (patch size 1).
        geo_depth: on NDC scenes, the depth L_geo compares: "ray" (the NDC ray parameter in
            [0, 1], the code's) or "metric" (world z, unbounded for far rays).
        coarse_color_weight: photometric weight of every coarser scale at step 0; it decays with
            the learning rate (times lr_decay_ratio by the end).
        novel_rays: rays from unseen poses per step, as novel_patch x novel_patch patches.
        novel_poses: size of the pool of unseen poses (drawn once from the seed).
        smooth_weight: depth smoothness on the unseen patches (all scales).
        distortion_weight: distortion loss at step 0 (all scales); it grows as the learning rate decays
            (divided by lr_decay_ratio by the end).
        occlusion_weight, occlusion_range: FreeNeRF's occlusion loss (off by default, as in the code).
        mono_weight: Pearson loss between each scale's depth and the monocular depth the scene
            supplies (``<image>.depth.npy`` / ``.exr``), per training view; off by default (the
            method without learned priors).
    """

    steps: int = 5000
    batch_rays: int = 1024
    n_voxel_init: int = 128 ** 3
    n_voxel_final: int = 300 ** 3
    upsample_steps: tuple[int, ...] = (500, 1000, 1500, 2000, 2500, 3000)
    alpha_mask_steps: tuple[int, ...] = (1000, 2000)
    density_components: tuple[int, int, int] = (16, 16, 16)
    app_components: tuple[int, int, int] = (48, 48, 48)
    lr_grid: float = 0.04
    lr_net: float = 2e-3
    lr_decay_ratio: float = 0.05
    l1_initial: float = 8e-6
    l1_rest: float = 4e-6
    tv_density: float = 0.4
    tv_app: float = 1e-7
    scale_factors: tuple[int, ...] = (1, 4, 16)
    downsample: str = "nearest"
    patch_size: int = 15
    geo_weight: float = 0.01
    geo_threshold: float = 0.9
    geo_novel: bool = True
    geo_depth: str = "ray"
    coarse_color_weight: float = 1.0
    novel_rays: int = 1024
    novel_patch: int = 2
    novel_poses: int = 1000
    smooth_weight: float = 50.0
    distortion_weight: float = 0.01
    occlusion_weight: float = 0.0
    occlusion_range: int = 10
    mono_weight: float = 0.0

    def __post_init__(self):
        if self.downsample not in MODES:
            raise ValueError(f"downsample must be one of {MODES}, not {self.downsample!r}")
        if self.geo_depth not in DEPTHS:
            raise ValueError(f"geo_depth must be one of {DEPTHS}, not {self.geo_depth!r}")
        if self.patch_size < 1 or self.patch_size % 2 != 1:
            raise ValueError(f"patch_size must be a positive odd integer, not {self.patch_size}")
        if not self.scale_factors or self.scale_factors[0] != 1:
            raise ValueError(f"scale_factors must start with 1 (the shared full grid), not {self.scale_factors}")
        if self.novel_rays % (self.novel_patch ** 2):
            raise ValueError(f"novel_rays ({self.novel_rays}) must be whole {self.novel_patch}x{self.novel_patch} "
                             "patches")

    @classmethod
    def defaults_for(cls, scene: Scene) -> "FrugalNeRFConfig":
        """The FrugalNeRF code's 2-view config for this kind of scene (LLFF, RealEstate-10K or DTU).

        One departure: on NDC (LLFF) scenes L_geo compares the NDC ray parameter, as the code does,
        but with weight 10 instead of the code's 0.01, at which it had no measurable effect here
        (the best weight probed on two layouts of the built-in forward scene; docs/fewshot.md).
        """
        base = cls()
        if scene.ndc:  # LLFF 2-view
            base = dataclasses.replace(
                base, batch_rays=4096, novel_rays=4096, n_voxel_init=64 ** 3, n_voxel_final=640 ** 3,
                lr_grid=0.08, lr_net=4e-3, lr_decay_ratio=0.025, density_components=(16, 4, 4),
                app_components=(48, 12, 12), view_pe=0, feat_pe=0, density_activation="relu", l1_initial=0.0,
                l1_rest=0.0, tv_density=0.1, tv_app=0.1, patch_size=5, coarse_color_weight=10.0,
                smooth_weight=0.005, distortion_weight=5e-4, geo_weight=10.0)
        elif scene.fmt == "re10k":
            base = dataclasses.replace(
                base, batch_rays=8192, n_voxel_init=128 ** 3, n_voxel_final=640 ** 3,
                upsample_steps=(1000, 1500, 2000, 2750), lr_grid=0.08, lr_net=4e-3, lr_decay_ratio=0.025,
                tv_density=0.05, tv_app=0.01, smooth_weight=0.0, distortion_weight=0.0)
        return base

    @classmethod
    def fast_settings(cls, scene: Scene, steps: int) -> dict:
        """TensoRF's fast preset plus 512 unseen-pose rays per step (the code: as many as training rays)
        and scale factors (1, 2, 4).

        The paper's factors (1, 4, 16) are for the code's 640^3 grid, whose coarsest scale is 40^3. The
        fast grid is sized to the images (80^3 at 64 x 48), so there factor 16 keeps 5 points per axis
        and 4 of 64 samples per ray: that scale's depth takes one of 4 values, and as a pseudo depth it
        drags the other scales to them (docs/fewshot.md: 1, 2, 4 was chosen on another
        layout of the forward scene).
        """
        return {**fast_preset(scene, steps), "novel_rays": 512, "scale_factors": FAST_SCALE_FACTORS}

    def lr_factor(self) -> float:
        """Per-step learning-rate factor: lr_decay_ratio ** (1 / steps)."""
        return self.lr_decay_ratio ** (1.0 / max(self.steps, 1))


@dataclasses.dataclass(frozen=True)
class StepPlan:
    """Static shape of a FrugalNeRF step (hashable: a change recompiles)."""

    settings: tuple[RenderSettings, ...]
    novel_settings: tuple[RenderSettings, ...]
    factors: tuple[int, ...]
    mode: str
    batch_rays: int
    novel_rays: int
    novel_patch: int
    patch_size: int
    height: int
    width: int
    ndc: bool


def coarse_settings(settings: RenderSettings, factor: int) -> RenderSettings:
    """A scale's sampling: ``factor`` times the step, ``factor`` times fewer samples, no budgets. (A step
    taken from the field's voxel, ``step_ratio``, follows the coarse view's voxel by itself.)"""
    n = max(2, math.ceil(settings.n_samples / factor))
    step = scale_step(settings.step, factor) if settings.sampling == "box" else settings.step
    return dataclasses.replace(settings, n_samples=n, step=step, density_budget=math.inf, color_budget=math.inf)


def novel_poses(scene: Scene, n: int, seed: int) -> np.ndarray:
    """(n, 4, 4) unseen poses near the training cameras: random spiral-box poses for forward-facing
    scenes, jittered sphere poses around the box centre for object scenes."""
    rng = np.random.default_rng(seed)
    train = scene.c2w[scene.train_ids]
    if scene.ndc or scene.fmt in ("llff", "re10k"):
        return cameras.random_spiral_poses(train, scene.near, scene.far, n, rng)
    centre = np.asarray(scene.bbox, dtype=np.float64).mean(0)
    return cameras.jittered_sphere_poses(train, centre, n, rng)


def view_data(scene: Scene, seed: int, n_poses: int, mono: bool = False) -> dict:
    """Arrays a step reads besides the ray table: training images and cameras, each view's nearest other
    view, unseen poses (and the monocular depth of every training ray)."""
    ids = np.asarray(scene.train_ids)
    if len(ids) < 2:
        raise ValueError(f"FrugalNeRF needs at least 2 training views (geometric adaptation reprojects into "
                         f"another view); the scene has {len(ids)}")
    c2w = scene.c2w[ids].astype(np.float32)
    centres = c2w[:, :3, 3]
    poses = novel_poses(scene, n_poses, seed).astype(np.float32)
    d_novel = ((poses[:, None, :3, 3] - centres[None]) ** 2).sum(-1)
    extra = {}
    if mono:
        if scene.mono_depth is None:
            raise ValueError(f"mono_weight > 0 needs monocular depth maps next to the training images "
                             f"(<image stem>.depth.npy or .depth.exr); {scene.path or scene.name} has none")
        extra["mono"] = jnp.asarray(scene.mono_depth[ids].reshape(-1), jnp.float32)
    return {**extra, "images": jnp.asarray(scene.images[ids], jnp.float32), "K": jnp.asarray(scene.intrinsics[ids], jnp.float32),
            "c2w": jnp.asarray(c2w), "nearest": nearest_views(c2w),
            "novel_c2w": jnp.asarray(poses), "novel_K": jnp.asarray(scene.intrinsics[ids[0]], jnp.float32),
            "novel_nearest": jnp.asarray(d_novel.argmin(1), jnp.int32)}


def sample_train_batch(key, data: dict, plan: StepPlan):
    """Random training rays with their patches: (batch, origins, directions). The batch holds a row of
    every array of the ray table ``data["rays"]`` for each ray, the views and the rays' patches."""
    H, W, B = plan.height, plan.width, plan.batch_rays
    rays = data["rays"]
    idx = jax.random.randint(key, (B,), 0, rays["rgb"].shape[0])
    view, pix = idx // (H * W), idx % (H * W)
    centre = jnp.stack([pix % W + 0.5, pix // W + 0.5], axis=-1).astype(jnp.float32)
    uv = centre[:, None, :] + patch_offsets(plan.patch_size)[None]
    rgb, _ = jax.vmap(lambda q, v: sample_image(data["images"], q, view=v))(uv, view)  # borders clamp
    if "mono" in data:
        batch_mono = {"mono_depth": data["mono"][idx], "mono_group": view}
    else:
        batch_mono = {}
    batch = {**{k: v[idx] for k, v in rays.items()}, **batch_mono,
             "views": {k: data[k] for k in ("images", "K", "c2w")},
             "patch": {"src": view, "dst": data["nearest"][view], "uv": uv, "rgb": rgb}}
    return batch, batch["origins"], batch["directions"]


def sample_novel_batch(key, data: dict, plan: StepPlan):
    """Patches from random unseen poses (patch-major, row-major inside a patch): (batch, origins, directions)."""
    p, H, W = plan.novel_patch, plan.height, plan.width
    n = plan.novel_rays // (p * p)
    k_pose, k_r, k_c = jax.random.split(key, 3)
    pose = jax.random.randint(k_pose, (n,), 0, data["novel_c2w"].shape[0])
    top = jax.random.randint(k_r, (n,), 0, H - p + 1)
    left = jax.random.randint(k_c, (n,), 0, W - p + 1)
    dv, du = jnp.meshgrid(jnp.arange(p), jnp.arange(p), indexing="ij")
    u = (left[:, None] + du.ravel()[None] + 0.5).reshape(-1)
    v = (top[:, None] + dv.ravel()[None] + 0.5).reshape(-1)
    uv = jnp.stack([u, v], axis=-1).astype(jnp.float32)
    pose = jnp.repeat(pose, p * p)
    c2w = data["novel_c2w"][pose]
    K = jnp.broadcast_to(data["novel_K"], (uv.shape[0], 3, 3))
    o, d = cameras.pixel_rays(K, c2w, uv)
    if plan.ndc:
        o, d = cameras.ndc_rays(o, d, data["novel_K"][0, 0], data["novel_K"][1, 1], W, H, NDC_NEAR)
    batch = {"patch": {"uv": uv[:, None, :], "K_src": K, "c2w_src": c2w, "dst": data["novel_nearest"][pose]}}
    return batch, o, d


def constrain_rays(batch: dict, origins, directions, mesh):
    """A sampled batch sharded over ``mesh``'s devices ray by ray; the training views it reprojects
    into (``batch["views"]``) stay whole on every device."""
    per_ray = {k: v for k, v in batch.items() if k != "views"}
    per_ray, origins, directions = constrain_batch((per_ray, origins, directions), mesh)
    return {k: v if k == "views" else per_ray[k] for k, v in batch.items()}, origins, directions


def frugal_loss(params, key, grid, data: dict, objective: dict, plan: StepPlan, mesh=None):
    """The FrugalNeRF objective on one random batch (sharded over ``mesh``'s devices, if any).
    Returns (total, logs)."""
    k_train, k_novel, k_render = jax.random.split(key, 3)
    batch, o, d = constrain_rays(*sample_train_batch(k_train, data, plan), mesh)
    fields = multiscale_fields(params, plan.factors, plan.mode)
    keys = jax.random.split(k_render, 2 * len(fields))
    outs = tuple(render_rays(f, grid, o, d, keys[i], s, randomize=True)
                 for i, (f, s) in enumerate(zip(fields, plan.settings)))
    novel_outs = ()
    if plan.novel_rays:
        batch["novel"], no, nd = constrain_rays(*sample_novel_batch(k_novel, data, plan), mesh)
        novel_outs = tuple(render_rays(f, grid, no, nd, keys[len(fields) + i], s, randomize=True)
                           for i, (f, s) in enumerate(zip(fields, plan.novel_settings)))
    fine = outs[0]  # the standard outputs are the full-resolution scale's
    total, values = evaluate(objective, {**fine, "scales": outs, "novel": novel_outs}, batch, params, key)
    logs = dict(values, psnr=mse_to_psnr(jnp.mean((fine["rgb"] - batch["rgb"]) ** 2)),
                occupied=fine["occupied"], density_overflow=fine["density_overflow"],
                color_overflow=fine["color_overflow"], density_evals=fine["density_evals"],
                color_evals=fine["color_evals"])
    for f, out in zip(plan.factors[1:], outs[1:]):
        logs[f"psnr_x{f}"] = mse_to_psnr(jnp.mean((out["rgb"] - batch["rgb"]) ** 2))
    return total, logs


def frugal_objective(cfg: FrugalNeRFConfig, scene: Scene, l1_weight: float) -> dict:
    """TensoRF's grid terms plus FrugalNeRF's per-scale and cross-scale terms (zero weights left out)."""
    S = len(cfg.scale_factors)
    coarse = [1.0] + [cfg.coarse_color_weight] * (S - 1)
    terms = {"rgb": PerScale(Photometric(), scale_weights=coarse)}
    terms.update(vm_regularisers(l1_weight, cfg.tv_density, cfg.tv_app))
    if cfg.geo_weight:
        terms["geo"] = GeometricAdaptation(scale_weights=[1.0 / f ** 2 for f in cfg.scale_factors],
                                           weight=cfg.geo_weight, threshold=cfg.geo_threshold,
                                           novel=cfg.geo_novel and cfg.novel_rays > 0, ndc=scene.ndc, near=NDC_NEAR,
                                           depth=cfg.geo_depth)
    if cfg.distortion_weight:
        terms["distortion"] = PerScale(Distortion(), scale_weights=[1.0] * S, weight=cfg.distortion_weight)
    if cfg.smooth_weight and cfg.novel_rays:
        terms["smooth"] = PerScale(DepthSmoothness(patch_size=cfg.novel_patch), scale_weights=[1.0] * S,
                                   weight=cfg.smooth_weight, source="novel")
    if cfg.mono_weight:
        terms["mono"] = PerScale(PearsonDepth(n_groups=len(scene.train_ids)), scale_weights=[1.0] * S,
                                 weight=cfg.mono_weight)
    if cfg.occlusion_weight:
        terms["occlusion"] = PerScale(Occlusion(reg_range=cfg.occlusion_range), scale_weights=[1.0] * S,
                                      weight=cfg.occlusion_weight)
    return terms


class FrugalNeRFRun(TensoRFRun):
    """A FrugalNeRF run: TensoRF's schedule (grid growth, alpha mask, budgets) with the multi-scale loss.

    Loss terms see the full-resolution scale's standard outputs (``rgb``, ``depth``, ``opacity``,
    ``weights``, ``t``), plus ``out["scales"]`` (one output per scale factor, finest first) and
    ``out["novel"]`` (the same for the unseen-pose rays, ``batch["novel"]``; empty without them).
    Extra curve columns: the coarse scales' training PSNR (``psnr_x<f>``), the pseudo-depth
    acceptance rate (``geo_accept``) and which scale won (``geo_pick_<s>``).
    """

    name = "frugalnerf"
    loss_fn = staticmethod(frugal_loss)

    def __init__(self, cfg: FrugalNeRFConfig, scene: Scene):
        super().__init__(cfg, scene)
        self.data = on_mesh(view_data(scene, cfg.seed, cfg.novel_poses, mono=cfg.mono_weight > 0), self.mesh)
        self.curve_extras = tuple(f"psnr_x{f}" for f in cfg.scale_factors[1:])  # the terms' logs follow

    def initial_objective(self) -> dict:
        return frugal_objective(self.cfg, self.scene, self.l1_weight(0))

    def ray_batches(self) -> dict:
        """Training rays and unseen-pose rays: both are split over ``cfg.devices``."""
        return {"batch_rays": self.cfg.batch_rays, "novel_rays": self.cfg.novel_rays}

    def step_objective(self) -> dict:
        """The objective at the current step: coarse colour weights decay, distortion grows."""
        cfg, obj = self.cfg, dict(self.objective)
        g = cfg.lr_factor() ** self.step
        if "rgb" in obj:
            S = len(cfg.scale_factors)
            obj["rgb"] = eqx.tree_at(lambda t: t.scale_weights, obj["rgb"],
                                     jnp.asarray([1.0] + [cfg.coarse_color_weight * g] * (S - 1), jnp.float32))
        if "distortion" in obj:
            obj["distortion"] = eqx.tree_at(lambda t: t.weight, obj["distortion"],
                                            jnp.asarray(cfg.distortion_weight / g, jnp.float32))
        return obj

    def _refresh_settings(self):
        super()._refresh_settings()
        cfg, s = self.cfg, self.settings
        factors = effective_factors(self.state.params.resolution, cfg.scale_factors)
        per_scale = tuple(s if f == 1 else coarse_settings(s, f) for f in factors)
        novel = tuple(coarse_settings(s, f) for f in factors)
        self.plan = StepPlan(settings=per_scale, novel_settings=novel, factors=factors,
                             mode=cfg.downsample, batch_rays=cfg.batch_rays, novel_rays=cfg.novel_rays,
                             novel_patch=cfg.novel_patch, patch_size=cfg.patch_size, height=self.scene.height,
                             width=self.scene.width, ndc=self.scene.ndc)

    def step_args(self) -> tuple:
        return self.step_data(), self.step_objective(), self.plan, self.mesh

    def step_data(self) -> dict:
        """What a step samples from: the ray table (``data["rays"]``) and the views' arrays."""
        return {**self.data, "rays": self.rays}

    def render_view(self, view: int | None = None, c2w=None, K=None, factor: int = 1) -> dict:
        """Render at the full grid (``factor`` 1, the test-time model) or at a coarser scale."""
        if factor == 1:
            return super().render_view(view, c2w=c2w, K=K)
        H, W = self.scene.height, self.scene.width
        o, d = view_rays(self.scene, view) if view is not None else camera_rays(K, c2w, H, W, self.scene.ndc)
        factor = effective_factors(self.state.params.resolution, (factor,))[0]
        field = scale_view(self.state.params, factor, self.cfg.downsample)
        out = render_image_rays(field, self.grid, o, d, coarse_settings(self.settings, factor), self.cfg.eval_chunk)
        return as_images(out, H, W)

    def extra_renders(self, rundir, views) -> None:
        """Depth of every scale for ``views``: EXR in ``depth/`` and a shared-range PNG in ``renders/``."""
        for v in views:
            depths = {f: self.render_view(int(v), factor=f)["depth"] for f in self.cfg.scale_factors}
            lo = min(float(np.min(d)) for d in depths.values())
            hi = max(float(np.max(d)) for d in depths.values())
            for f, d in depths.items():
                write_exr(rundir.file("depth", f"test_{int(v):03d}_x{f}.exr"), d.astype(np.float32))
                gray = np.clip((d - lo) / max(hi - lo, 1e-8), 0.0, 1.0)
                write_png(rundir.file("renders", f"test_{int(v):03d}_depth_x{f}.png"),
                          np.repeat(gray[..., None], 3, axis=-1))


def effective_factors(resolution, factors) -> tuple[int, ...]:
    """The scale factors a grid of ``resolution`` points per axis can hold: a factor is capped at
    ``min(resolution) - 1`` (a strided view needs two points per axis), e.g. after the box shrinks."""
    cap = int(np.min(np.asarray(resolution))) - 1
    return tuple(max(1, min(int(f), cap)) for f in factors)
