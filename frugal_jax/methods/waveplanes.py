"""WavePlanes (Azzarelli et al. 2023): dynamic (and static) scenes on wavelet-coefficient planes.

The config's defaults are the WavePlanes code's D-NeRF settings (``configs/final/D-NeRF``):
256^3 x 100 planes of 64 features as coif4 coefficients at 2 levels, HP fusion, a 4-layer
linear decoder, Adam at 0.01 with a 512-step linear warm-up and cosine decay, plane TV 1e-4,
SST 0.1 and space-time L1 1e-5. Samples are placed by an occupancy grid that holds where
any time has density (the code uses proposal networks instead).

:class:`PlaneRun` is the run shared with the K-Planes baseline (:mod:`.kplanes`): a pure
jitted step on rays with capture times, an occupancy grid over the union of times,
budgets, the static/dynamic split renders and compression at the end.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..data.scene import Scene
from ..fields.moving import MaskedDensity, alpha_over_time, moving_voxels, time_away
from ..fields.planes import STATIC_REDUCTIONS
from ..fields.waveplanes import WavePlanes
from ..io import write_png
from ..io.compressed import load_compressed, raw_bytes, save_compressed
from ..losses import Photometric, SampleDensityL1, evaluate
from ..losses.planes import PlaneTV, TimeL1, TimeSmoothness
from ..metrics import mse_to_psnr, psnr, ssim
from ..render.images import as_images, finite_or_none, grown_budgets, measure_budgets, render_image_rays
from ..render.occupancy import OccupancyGrid, dense_points, density_at, dilate
from ..render.volume import RenderSettings, render_counts, render_rays
from ..train.presets import with_preset
from ..train.rays import camera_rays, ray_table, view_rays
from ..train.sharding import method_mesh, on_mesh, random_batch
from ..train.state import TrainState, init_state, make_train_step
from ..viz import plot_coefficients
from .static_refit import (AGREE_MSE, AGREE_ROUNDS, AGREE_TOL, REFIT_LR, REFIT_MAX_WEIGHT, REFIT_STEPS, RESIDUAL_ADMIT,
                           RESIDUAL_DROP, refit_static, residual_round, still_rays)
from .view_agreement import ImageRays


#: How :meth:`WavePlanesRun.static_field` removes the moving content: each space-time plane made constant
#: in time (:data:`frugal_jax.fields.planes.STATIC_REDUCTIONS`); ``"masked"``: the median planes with
#: zero density in the voxels of the moving content and the full field around them at the time that content
#: is away (:mod:`frugal_jax.fields.moving`); ``"refit"``: the median planes without those voxels, their
#: space planes and decoder trained again on the training rays the moving content leaves alone
#: (:mod:`.static_refit`).
STATIC_SPLITS = (*STATIC_REDUCTIONS, "masked", "refit")


def check_static_split(split: str) -> str:
    if split not in STATIC_SPLITS:
        raise ValueError(f"unknown static split {split!r}; use one of {STATIC_SPLITS}")
    return split


#: the config settings besides ``refit_*`` that :meth:`WavePlanesRun.refit` reads
REFIT_READS = ("batch_rays", "plane_tv", "budget_margin", "seed")


@dataclasses.dataclass(frozen=True)
class WavePlanesConfig:
    """WavePlanes hyper-parameters; names follow the code, defaults its D-NeRF config."""

    steps: int = 30000
    batch_rays: int = 4096
    resolution: tuple[int, ...] = (256, 256, 256, 100)
    n_features: int = 64
    levels: int = 2
    wavelet: str = "coif4"
    fusion: str = "hp"
    level_scale: tuple[float, ...] = ()
    decoder_width: int = 128
    decoder_layers: int = 4
    density_shift: float = -1.0
    lr: float = 0.01
    warmup_steps: int = 512
    plane_tv: float = 1e-4
    time_smoothness: float = 0.1
    time_l1: float = 1e-5
    directional_sst: bool = False
    density_l1: float = 0.0
    n_samples: int = 192
    ndc_samples: int = 128
    occupancy_steps: tuple[int, ...] = (2000, 4000, 8000)
    occupancy_resolution: int = 128
    occupancy_times: int = 16
    occupancy_threshold: float = 1e-3
    weight_threshold: float = 1e-4
    budget_margin: float = 1.3
    compress_threshold: float = 0.1
    static_split: str = "median"  # the static render: one of STATIC_SPLITS (WavePlanesRun.static_field)
    refit_steps: int = REFIT_STEPS  # the "refit" static split (methods/static_refit.py)
    refit_lr: float = REFIT_LR
    refit_max_weight: float = REFIT_MAX_WEIGHT
    refit_agree_mse: float | None = AGREE_MSE  # None: no ray the weight test drops is kept again
    refit_agree_tol: float = AGREE_TOL
    refit_agree_rounds: int = AGREE_ROUNDS
    refit_disagree_mse: float | None = None  # None: no disagreement test (static_refit.disagreeing_edges)
    refit_outline_mse: float | None = None  # None: no outline test (static_refit.outline_mismatch)
    refit_residual_rounds: int = 1  # rounds of static_refit.residual_round, each after a refit (0: none)
    refit_residual_drop: float | None = RESIDUAL_DROP
    refit_residual_admit: float | None = RESIDUAL_ADMIT
    refit_plane_tv: float | None = None  # None: the run's plane_tv
    eval_chunk: int = 4096
    seed: int = 0
    devices: int = 1  # data parallelism: every step's rays split over this many devices (frugal_jax.train.sharding)

    def __post_init__(self):
        check_static_split(self.static_split)
        if self.refit_residual_rounds < 0:
            raise ValueError(f"refit_residual_rounds must be 0 or more, got {self.refit_residual_rounds}")

    @classmethod
    def for_scene(cls, scene: Scene, steps: int | None = None, preset: str = "paper", **overrides):
        """The code's config for this scene (static scenes get three planes), scaled to ``steps``;
        ``preset="fast"`` sizes planes and decoder for CPU runs (:meth:`fast_settings`)."""
        base = cls()
        if steps is not None and steps != base.steps:
            scale = steps / base.steps
            base = dataclasses.replace(base, steps=steps, warmup_steps=min(base.warmup_steps, max(1, steps // 10)),
                                       occupancy_steps=tuple(sorted({max(1, round(s * scale))
                                                                     for s in base.occupancy_steps})))
        return with_preset(base, cls, scene, preset, overrides)

    @classmethod
    def fast_settings(cls, scene: Scene, steps: int) -> dict:
        """Planes about one point per pixel across the box (a multiple of 2^levels), 32 time points,
        16 features, a 2-layer 64-wide decoder, occupancy at 64^3 from 20 % of the run, 2048-ray batches."""
        side = 2 ** 4 * max(1, int(round(max(scene.width, scene.height) / 2 ** 4)))
        return {"resolution": (side, side, side, 32), "n_features": 16, "decoder_width": 64, "decoder_layers": 2,
                "batch_rays": 2048, "n_samples": 2 * side, "occupancy_resolution": 64,
                "occupancy_steps": tuple(sorted({max(1, round(f * steps)) for f in (0.2, 0.5)})),
                "occupancy_times": 8}

    def objective(self, dynamic: bool) -> dict:
        """Photometric MSE, plane TV, optionally L1 on the sampled densities and, for dynamic scenes,
        SST and space-time L1."""
        terms = {"rgb": Photometric(), "plane_tv": PlaneTV(weight=self.plane_tv)}
        if self.density_l1:
            terms["density_l1"] = SampleDensityL1(weight=self.density_l1)
        if dynamic:
            terms["time_smooth"] = TimeSmoothness(weight=self.time_smoothness, directional=self.directional_sst)
            terms["time_l1"] = TimeL1(weight=self.time_l1)
        return terms

    def optimizer(self, field) -> optax.GradientTransformation:
        return build_optimizer(self, field)

    def build_field(self, scene: Scene, key):
        return WavePlanes(scene.bbox, self.resolution, key=key, n_features=self.n_features, levels=self.levels,
                          wavelet=self.wavelet, fusion=self.fusion, dynamic=scene.times is not None,
                          level_scale=self.level_scale or None, decoder_width=self.decoder_width,
                          decoder_layers=self.decoder_layers, density_shift=self.density_shift)


def planes_of(params):
    """The renderable plane field of the trained parameters (WavePlanes decodes its coefficients once)."""
    return params.decode() if hasattr(params, "decode") else params


def batch_loss(params, key, grid, rays, objective, settings: RenderSettings, batch_rays: int, mesh=None):
    """Objective on a random batch of training rays (with their capture times), sharded over ``mesh``'s
    devices if any. Returns (total, logs)."""
    k_idx, k_jit = jax.random.split(key)
    batch = random_batch(k_idx, rays, batch_rays, mesh)
    out = render_rays(planes_of(params), grid, batch["origins"], batch["directions"], k_jit, settings,
                      randomize=True, times=batch.get("times"))
    total, values = evaluate(objective, out, batch, params, key)
    return total, dict(values, psnr=mse_to_psnr(values["rgb"]), **render_counts(out))


def warmup_cosine(cfg) -> optax.Schedule:
    """The code's ``warmup_cosine``: linear from 0 to ``lr`` over ``warmup_steps``, then cosine to 0 at ``steps``."""
    return optax.warmup_cosine_decay_schedule(0.0, cfg.lr, min(cfg.warmup_steps, cfg.steps - 1), cfg.steps, 0.0)


def param_labels(field):
    """'train' for every array leaf but the box, which is 'frozen' (rays are clipped to it, so
    it would otherwise receive gradients and move)."""
    labels = jax.tree_util.tree_map(lambda _: "train", eqx.filter(field, eqx.is_array))
    return eqx.tree_at(lambda f: f.aabb, labels, "frozen")


def build_optimizer(cfg, field) -> optax.GradientTransformation:
    """Adam on the warm-up cosine schedule; the box is frozen."""
    return optax.multi_transform({"train": optax.adam(warmup_cosine(cfg)), "frozen": optax.set_to_zero()},
                                 param_labels(field))


def render_settings(cfg, scene: Scene, density_budget: float, color_budget: float) -> RenderSettings:
    """NDC bins for forward scenes, else ``n_samples`` fixed steps across the box diagonal."""
    background = None if scene.background is None else tuple(float(c) for c in scene.background)
    if scene.ndc:
        return RenderSettings(n_samples=cfg.ndc_samples, near=0.0, far=1.0, sampling="stratified",
                              density_budget=density_budget, color_budget=color_budget,
                              weight_threshold=cfg.weight_threshold, background=background)
    diag = float(np.linalg.norm(np.subtract(*scene.bbox[::-1])))
    return RenderSettings(n_samples=cfg.n_samples, near=float(scene.near), far=float(scene.far), sampling="box",
                          step=diag / cfg.n_samples, density_budget=density_budget, color_budget=color_budget,
                          weight_threshold=cfg.weight_threshold, background=background)


def occupancy_over_time(field, aabb, resolution: int, times, step: float, threshold: float,
                        chunk: int = 131072) -> OccupancyGrid:
    """Voxels where alpha = 1 - exp(-sigma step) reaches ``threshold`` at any of ``times`` (or, for a
    static field, at all), dilated by one voxel."""
    reso = (resolution,) * 3
    pts = dense_points(aabb, reso).reshape(-1, 3)
    sigma = jnp.zeros(pts.shape[0])
    for t in ([None] if times is None else times):
        parts = []
        for i in range(0, pts.shape[0], chunk):
            x = pts[i:i + chunk]
            tt = None if t is None else jnp.full((x.shape[0],), t, jnp.float32)
            parts.append(density_at(field, x, tt))
        sigma = jnp.maximum(sigma, jnp.concatenate(parts))
    alpha = 1.0 - jnp.exp(-sigma * step)
    return OccupancyGrid(mask=dilate(alpha.reshape(reso) >= threshold), aabb=jnp.asarray(aabb, jnp.float32))


class PlaneRun:
    """A training run of a field on an occupancy grid, following train/loop.py's protocol.

    The config gives ``build_field(scene, key)``, ``objective(dynamic)``, ``optimizer(field)`` and
    ``devices`` (the rays of a step are sharded over ``mesh``, None for one device);
    WavePlanes, K-Planes and NeRF2Mesh's stage 1 subclass it.
    """

    name = "waveplanes"
    loss_fn = staticmethod(batch_loss)

    def __init__(self, cfg, scene: Scene):
        self.cfg, self.scene = cfg, scene
        self.dynamic = scene.times is not None
        self.mesh = method_mesh(cfg.devices, batch_rays=cfg.batch_rays)
        table = ray_table(scene, scene.train_ids)
        rays = {k: jnp.asarray(table[k]) for k in ("origins", "directions", "rgb")}
        if self.dynamic:
            rays["times"] = jnp.asarray(scene.times[table["view"]], jnp.float32)
        self.rays = on_mesh(rays, self.mesh)
        key = jax.random.PRNGKey(cfg.seed)
        k_field, k_state = jax.random.split(key)
        self.grid = None
        self.density_budget = self.color_budget = math.inf
        self.objective = cfg.objective(self.dynamic)
        field = cfg.build_field(scene, k_field)
        self.optimizer = cfg.optimizer(field)
        self.state = init_state(field, self.optimizer, k_state)
        self._train_step = make_train_step(self.loss_fn, self.optimizer)
        self._refit = None  # (params, settings it reads, field): the "refit" static split made last
        self._moving = None  # (params, moving_content of them): alpha over time is seconds of rendering
        self._refresh_settings()

    @property
    def step(self) -> int:
        return int(self.state.step)

    def _refresh_settings(self):
        self.settings = render_settings(self.cfg, self.scene, self.density_budget, self.color_budget)

    @property
    def sample_step(self) -> float:
        return self.settings.step if self.settings.sampling == "box" else 1.0 / self.settings.n_samples

    @property
    def occupancy_alpha(self) -> float:
        """Alpha of one sample step above which a voxel is occupied."""
        return self.cfg.occupancy_threshold

    def update_occupancy(self):
        """Recompute the occupancy grid over the union of times; keep the old one if it would be empty."""
        cfg = self.cfg
        times = np.linspace(0.0, 1.0, cfg.occupancy_times) if self.dynamic else None
        grid = occupancy_over_time(planes_of(self.state.params), np.asarray(self.scene.bbox, np.float32), cfg.occupancy_resolution, times,
                                   self.sample_step, self.occupancy_alpha)
        if bool(jnp.any(grid.mask)):
            self.grid = grid
            self._set_budgets()

    def _set_budgets(self):
        self.density_budget, self.color_budget = measure_budgets(planes_of(self.state.params), self.grid, self.rays,
                                                                 self.settings, self.cfg.budget_margin)
        self._refresh_settings()

    def grow_budgets(self, logs):
        old = (self.density_budget, self.color_budget)
        self.density_budget, self.color_budget = grown_budgets(logs, self.cfg.batch_rays, self.cfg.budget_margin,
                                                               *old)
        if (self.density_budget, self.color_budget) != old:
            self._refresh_settings()

    def step_objective(self) -> dict:
        """The objective the next step evaluates."""
        return self.objective

    def train_step(self) -> dict:
        if self.step in self.cfg.occupancy_steps:
            self.update_occupancy()
        self.state, self.grid = on_mesh((self.state, self.grid), self.mesh)
        self.state, logs = self._train_step(self.state, self.grid, self.rays, self.step_objective(), self.settings,
                                            self.cfg.batch_rays, self.mesh)
        logs = {k: float(v) for k, v in logs.items()}
        self.grow_budgets(logs)
        return logs

    # -- rendering ------------------------------------------------------------------------------
    def ray_renderer(self):
        """The run's renderer as a differentiable ``(params, origins, directions, times=None) -> outputs``
        (no jitter; the current occupancy grid and budgets)."""
        grid, settings = self.grid, self.settings
        return lambda params, o, d, times=None: render_rays(planes_of(params), grid, o, d, jax.random.PRNGKey(0),
                                                            settings, randomize=False, times=times)

    def render_view(self, view: int | None = None, c2w=None, K=None, time: float | None = None, field=None) -> dict:
        """Render a scene view (at its capture time), or any pose c2w / K at ``time`` in [0, 1].

        ``field`` renders other parameters of the same shape (e.g. the static part, a compressed copy).
        """
        H, W = self.scene.height, self.scene.width
        if view is not None:
            o, d = view_rays(self.scene, view)
            if time is None and self.dynamic:
                time = float(self.scene.times[view])
        else:
            o, d = camera_rays(K, c2w, H, W, self.scene.ndc)
        if self.dynamic and time is None:
            raise ValueError("a dynamic run renders at a time: pass time in [0, 1]")
        if time is not None and not 0.0 <= time <= 1.0:
            raise ValueError(f"time must be in [0, 1], got {time}")
        times = None if not self.dynamic else np.full(o.shape[0], time, np.float32)
        params = self.state.params if field is None else field
        out = render_image_rays(planes_of(params), self.grid, o, d, self.settings, self.cfg.eval_chunk, times)
        return as_images(out, H, W)

    def render_field(self):
        """The field the renderer evaluates (WavePlanes' planes decoded once)."""
        return planes_of(self.state.params)

    def static_field(self, split: str | None = None):
        """The static part of the trained field (``split`` of :data:`STATIC_SPLITS`, default the config's
        ``static_split``): ``"median"`` / ``"mean"`` replace each space-time plane by its median / mean over
        time, ``"identity"`` zeroes every space-time coefficient (the paper's split; see
        :func:`frugal_jax.fields.planes.time_reduced`), ``"masked"`` also removes the density of the
        voxels whose alpha changes over time, whole objects with their cores
        (:func:`frugal_jax.fields.moving.moving_voxels`), and renders the voxels next to them with the
        full field at the time the moving content is farthest from them
        (:func:`frugal_jax.fields.moving.time_away`); ``"refit"`` trains the space planes and decoder of
        the median planes without those voxels again, on the training rays the moving content leaves
        alone (:meth:`refitted_static`; minutes of training on a CPU)."""
        split = check_static_split(self.cfg.static_split if split is None else split)
        if split in STATIC_REDUCTIONS:
            return self.state.params.static_only(split)
        self._require_dynamic(f"the {split!r} static split")
        if split == "refit":
            return self.refitted_static()
        full, median, alpha, moving = self.moving_content()
        return MaskedDensity.from_voxels(median, moving, dynamic=full, away=time_away(alpha, moving))

    def _require_dynamic(self, what: str) -> None:
        """Refuse ``what`` (a phrase naming it) on a run of a static scene, which has no moving content."""
        if not self.dynamic:
            raise ValueError(f"{what} needs a dynamic run: a static scene has no moving content")

    def moving_content(self):
        """The renderable full field, its temporal-median part, alpha over time and the voxels of its
        moving content (:func:`frugal_jax.fields.moving.moving_voxels`), shared by the masked and refit splits
        and kept until the parameters change."""
        self._require_dynamic("moving_content")
        params = self.state.params
        if self._moving is None or self._moving[0] is not params:
            full = planes_of(params)
            alpha = alpha_over_time(full)
            self._moving = (params, (full, planes_of(params.static_only("median")), alpha, moving_voxels(alpha)))
        return self._moving[1]

    def refitted_static(self, progress: bool = False):
        """The ``"refit"`` static split (:meth:`refit` of the training rays), trained once per set of parameters
        (as :meth:`moving_content`) and of the settings it reads (``refit_*`` and :data:`REFIT_READS`) and kept."""
        cfg = self.cfg
        params = self.state.params
        settings = tuple(getattr(cfg, f.name) for f in dataclasses.fields(cfg)
                         if f.name.startswith("refit_") or f.name in REFIT_READS)
        if self._refit is None or self._refit[0] is not params or self._refit[1] != settings:
            self._refit = (params, settings, self.refit(progress=progress))
        return self._refit[2]

    def kept_rays(self, progress: bool = False, **changes) -> np.ndarray:
        """(M,) bool, one per training ray (``self.rays``): those that see only still content, on which the refit
        split trains (:func:`frugal_jax.methods.static_refit.still_rays` with the config's ``refit_*`` settings:
        the weight test, the agreement with the other views, the disagreement and outline tests), then revised by
        ``refit_residual_rounds`` residual rounds (:func:`~frugal_jax.methods.static_refit.residual_round`), each
        of a refit on the rays kept so far (minutes each on a CPU; ``progress``: its bar). ``changes``: config
        settings for this call only, as for :meth:`refit`."""
        self._require_dynamic("kept_rays")
        cfg = dataclasses.replace(self.cfg, **changes)
        full, median, _, moving = self.moving_content()
        layout = ImageRays.of(self.scene, self.scene.train_ids)
        keep = still_rays(full, MaskedDensity.from_voxels(median, moving), self.grid, self.rays, self.settings,
                          cfg.eval_chunk, max_weight=cfg.refit_max_weight, layout=layout,
                          agree_mse=cfg.refit_agree_mse, agree_tol=cfg.refit_agree_tol,
                          agree_rounds=cfg.refit_agree_rounds, disagree_mse=cfg.refit_disagree_mse,
                          outline_mse=cfg.refit_outline_mse)
        for _ in range(cfg.refit_residual_rounds):
            first = self.refit(keep=keep, progress=progress, **changes)
            keep = residual_round(keep, first, self.grid, self.rays, self.settings, cfg.eval_chunk, layout,
                                  drop_mse=cfg.refit_residual_drop, admit_mse=cfg.refit_residual_admit)
        return keep

    def refit(self, rays: dict | None = None, keep=None, static=None, progress: bool = False, **changes):
        """:func:`frugal_jax.methods.static_refit.refit_static` of this run's median part (or of ``static``, a
        plane field constant in time over the same box) without its moving voxels, with the config's
        ``refit_*`` settings, on ``rays`` (origins, directions, rgb, times; default the training rays), those
        ``keep`` selects if given (one bool per ray), else those that see only still content: on the training
        rays, whose images are known, :meth:`kept_rays`; on other rays, the weight test alone
        (:func:`~frugal_jax.methods.static_refit.still_rays`). ``changes``: config settings for this refit
        only (e.g. ``refit_plane_tv=1e-3``); the run's config stays as it is. Not kept:
        :meth:`refitted_static` keeps the refit split."""
        self._require_dynamic("the refit")
        cfg = dataclasses.replace(self.cfg, **changes)
        full, median, _, moving = self.moving_content()
        if static is not None and not np.allclose(np.asarray(static.aabb), np.asarray(median.aabb)):
            raise ValueError(f"the refit's start field spans {np.asarray(static.aabb).tolist()}, the run's box is "
                             f"{np.asarray(median.aabb).tolist()}: its moving voxels would land elsewhere")
        if rays is None and keep is None:
            keep = self.kept_rays(progress=progress, **changes)
        plane_tv = cfg.plane_tv if cfg.refit_plane_tv is None else cfg.refit_plane_tv
        field, _ = refit_static(median if static is None else static, full, moving, self.grid,
                                self.rays if rays is None else rays, self.settings, batch_rays=cfg.batch_rays,
                                plane_tv=plane_tv, chunk=cfg.eval_chunk, steps=cfg.refit_steps, lr=cfg.refit_lr,
                                max_weight=cfg.refit_max_weight, keep=keep, budget_margin=cfg.budget_margin,
                                seed=cfg.seed, progress=progress)
        return field

    def extra_renders(self, rundir, views) -> None:
        """The coefficient planes (WavePlanes) and, for dynamic runs, the static render
        (:meth:`static_field`) and |full - static| per test view."""
        if hasattr(self.state.params, "coefficients"):
            plot_coefficients(self.state.params, rundir.file("renders", "coefficients.png"),
                              title=f"|wavelet coefficients| ({self.cfg.wavelet}, {self.cfg.levels} levels)")
        if not self.dynamic:
            return
        static = self.static_field()
        for v in views:
            full = self.render_view(int(v))["rgb"]
            still = self.render_view(int(v), field=static)["rgb"]
            write_png(rundir.file("renders", f"test_{int(v):03d}_static.png"), np.clip(still, 0, 1))
            write_png(rundir.file("renders", f"test_{int(v):03d}_dynamic.png"), np.clip(np.abs(full - still), 0, 1))

    def extra_metrics(self, rundir, views) -> dict:
        """Compress the field into ``compressed/``, load it back and score the test views with it."""
        path = rundir.file("compressed", "field.xz")
        stats = save_compressed(path, self.state.params, self.cfg.compress_threshold)
        field = load_compressed(path, self.state.params)
        ps, ss = [], []
        for v in views:
            rgb = self.render_view(int(v), field=field)["rgb"]
            ps.append(float(psnr(rgb, self.scene.images[v])))
            ss.append(float(ssim(rgb, self.scene.images[v])))
        return {"model_mb_raw": raw_bytes(self.state.params) / 2 ** 20,
                "model_mb_compressed": stats["compressed_bytes"] / 2 ** 20, "compression_ratio": stats["ratio"],
                "compress_threshold": stats["threshold"], "kept_coefficients": stats["kept_fraction"],
                "psnr_compressed": float(np.mean(ps)), "ssim_compressed": float(np.mean(ss))}

    # -- checkpoints ------------------------------------------------------------------------------
    def checkpoint_meta(self) -> dict:
        return {"grid": None if self.grid is None else list(self.grid.mask.shape),
                "density_budget": finite_or_none(self.density_budget),
                "color_budget": finite_or_none(self.color_budget)}

    def checkpoint_tree(self):
        return {"state": self.state, "grid": self.grid}

    def like_tree(self, meta: dict):
        grid = None
        if meta["grid"] is not None:
            grid = OccupancyGrid(mask=jnp.zeros(meta["grid"], bool), aabb=jnp.zeros((2, 3)))
        return {"state": self.state, "grid": grid}

    def restore(self, tree, meta: dict):
        s = tree["state"]
        self.state = TrainState(s.params, s.opt_state, s.step, s.key)
        self.grid = tree["grid"]
        self.density_budget = math.inf if meta["density_budget"] is None else meta["density_budget"]
        self.color_budget = math.inf if meta["color_budget"] is None else meta["color_budget"]
        self._refresh_settings()


class WavePlanesRun(PlaneRun):
    """A WavePlanes run."""

    name = "waveplanes"
