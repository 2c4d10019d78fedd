"""TensoRF (Chen et al., ECCV 2022): the VM radiance field trained on posed images.

The config's defaults are the TensoRF code's Blender settings (``configs/lego.txt``);
:meth:`TensoRFConfig.for_scene` picks its LLFF settings for NDC scenes and rescales
the event schedule to the requested number of steps. :class:`TensoRFRun` owns the
mutable parts of a run (grid growth, alpha mask, budgets) around a pure jitted step.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..data.scene import Scene
from ..fields.tensorf import TensoRFVM, resolution_from_voxels
from ..losses import Photometric, evaluate, reweight
from ..losses.grid import vm_regularisers
from ..metrics import mse_to_psnr
from ..render.images import as_images, finite_or_none, grown_budgets, measure_budgets, render_image_rays
from ..render.occupancy import OccupancyGrid, dense_points, density_at, dilate, occupied_bounds
from ..render.volume import RenderSettings, render_counts, render_rays
from ..train.presets import fast_preset, with_preset
from ..train.rays import camera_rays, ray_table, view_rays
from ..train.schedules import exponential_decay, log_linear_voxels, scale_steps
from ..train.sharding import method_mesh, on_mesh, random_batch
from ..train.state import TrainState, init_state, make_train_step

REFERENCE_STEPS = 30000


@dataclasses.dataclass(frozen=True)
class TensoRFConfig:
    """TensoRF hyper-parameters; names follow the TensoRF code, defaults its Blender config."""

    steps: int = 30000
    batch_rays: int = 4096
    n_voxel_init: int = 128 ** 3
    n_voxel_final: int = 300 ** 3
    upsample_steps: tuple[int, ...] = (2000, 3000, 4000, 5500, 7000)
    alpha_mask_steps: tuple[int, ...] = (2000, 4000)
    density_components: tuple[int, int, int] = (16, 16, 16)
    app_components: tuple[int, int, int] = (48, 48, 48)
    app_dim: int = 27
    view_pe: int = 2
    feat_pe: int = 2
    mlp_width: int = 128
    density_activation: str = "softplus"
    density_shift: float = -10.0
    distance_scale: float = 25.0
    step_ratio: float = 0.5
    max_samples: int = 1_000_000
    ndc_samples: int = 128
    lr_grid: float = 0.02
    lr_net: float = 1e-3
    lr_decay_ratio: float = 0.1
    lr_upsample_reset: bool = True
    l1_initial: float = 8e-5
    l1_rest: float = 4e-5
    tv_density: float = 0.0
    tv_app: float = 0.0
    alpha_mask_threshold: float = 1e-4
    weight_threshold: float = 1e-4
    budget_margin: float = 1.3
    eval_chunk: int = 4096
    seed: int = 0
    devices: int = 1  # data parallelism: every step's rays split over this many devices (frugal_jax.train.sharding)

    @classmethod
    def for_scene(cls, scene: Scene, steps: int | None = None, preset: str = "paper",
                  **overrides) -> "TensoRFConfig":
        """The TensoRF code's config for this kind of scene, with its schedule scaled to ``steps``.

        ``preset="fast"`` sizes the model to the images for quick CPU runs (see :func:`fast_preset`).
        ``overrides`` are applied last, so an explicit schedule is kept as given.

        NDC (forward-facing) scenes get the LLFF config (``configs/flower.txt``): relu density,
        components (16, 4, 4) / (48, 12, 12), no positional encodings, TV 1.0 on both grids
        (times TensoRF's 1e-2 plane factor), 640^3 final voxels, one alpha-mask update.
        """
        base = cls.defaults_for(scene)
        if steps is not None and steps != base.steps:
            base = dataclasses.replace(base, steps=steps,
                                       upsample_steps=scale_steps(base.upsample_steps, base.steps, steps),
                                       alpha_mask_steps=scale_steps(base.alpha_mask_steps, base.steps, steps))
        return with_preset(base, cls, scene, preset, overrides)

    @classmethod
    def fast_settings(cls, scene: Scene, steps: int) -> dict:
        """The ``preset="fast"`` settings (see :func:`fast_preset`)."""
        return fast_preset(scene, steps)

    @classmethod
    def defaults_for(cls, scene: Scene) -> "TensoRFConfig":
        """The paper's settings for this kind of scene, before any step rescaling or preset."""
        base = cls()
        if scene.ndc:
            base = dataclasses.replace(
                base, steps=25000, n_voxel_final=640 ** 3, upsample_steps=(2000, 3000, 4000, 5500),
                alpha_mask_steps=(2500,), density_components=(16, 4, 4), app_components=(48, 12, 12),
                view_pe=0, feat_pe=0, density_activation="relu", l1_initial=0.0, l1_rest=0.0,
                tv_density=1e-2, tv_app=1e-2)
        return base


def build_field(cfg: TensoRFConfig, aabb, key, reso=None) -> TensoRFVM:
    """The VM field over ``aabb`` on ``reso`` (3,) grid points (default: ``cfg.n_voxel_init`` voxels)."""
    reso = resolution_from_voxels(cfg.n_voxel_init, aabb) if reso is None else np.asarray(reso)
    return TensoRFVM(aabb, reso, key=key,
                     density_components=cfg.density_components, app_components=cfg.app_components,
                     app_dim=cfg.app_dim, view_pe=cfg.view_pe, feat_pe=cfg.feat_pe, mlp_width=cfg.mlp_width,
                     density_shift=cfg.density_shift, distance_scale=cfg.distance_scale,
                     density_activation=cfg.density_activation)


def build_objective(cfg: TensoRFConfig, l1_weight: float) -> dict:
    """Photometric MSE, density L1 and (LLFF) TV terms."""
    return {"rgb": Photometric(), **vm_regularisers(l1_weight, cfg.tv_density, cfg.tv_app)}


def param_labels(field: TensoRFVM):
    """Optimiser group per leaf: 'grid' (planes, lines), 'net' (basis, MLP), 'frozen' (aabb)."""
    labels = jax.tree_util.tree_map(lambda _: "net", eqx.filter(field, eqx.is_array))
    grids = lambda f: (f.density_planes, f.density_lines, f.app_planes, f.app_lines)
    labels = eqx.tree_at(grids, labels, replace_fn=lambda sub: jax.tree_util.tree_map(lambda _: "grid", sub))
    return eqx.tree_at(lambda f: f.aabb, labels, "frozen")


def build_optimizer(cfg: TensoRFConfig, field: TensoRFVM, decay_steps: int,
                    start_step: int = 0) -> optax.GradientTransformation:
    """Adam(0.9, 0.99) with TensoRF's two learning rates, decayed by lr_decay_ratio over decay_steps.

    The decay counts from the optimiser's creation (TensoRF's ``lr_upsample_reset``);
    ``start_step`` > 0 continues it from that step instead.
    """
    def adam(lr):
        schedule = exponential_decay(lr, decay_steps, cfg.lr_decay_ratio)
        return optax.adam(lambda count: schedule(count + start_step), b1=0.9, b2=0.99)
    return optax.multi_transform({"grid": adam(cfg.lr_grid), "net": adam(cfg.lr_net), "frozen": optax.set_to_zero()},
                                 param_labels(field))


def render_settings(cfg: TensoRFConfig, field: TensoRFVM, scene: Scene, density_budget: float,
                    color_budget: float) -> RenderSettings:
    """Sampling for the field's current grid: step = step_ratio x mean voxel size (box) or NDC bins."""
    background = None if scene.background is None else tuple(float(c) for c in scene.background)
    if scene.ndc:
        return RenderSettings(n_samples=cfg.ndc_samples, near=0.0, far=1.0, sampling="stratified",
                              density_budget=density_budget, color_budget=color_budget,
                              weight_threshold=cfg.weight_threshold, background=background)
    aabb = np.asarray(field.aabb, dtype=np.float64)
    units = (aabb[1] - aabb[0]) / (field.resolution - 1)
    step = float(np.mean(units) * cfg.step_ratio)
    n = min(cfg.max_samples, int(np.linalg.norm(aabb[1] - aabb[0]) / step) + 1)
    return RenderSettings(n_samples=n, near=float(scene.near), far=float(scene.far), sampling="box", step=step,
                          density_budget=density_budget, color_budget=color_budget,
                          weight_threshold=cfg.weight_threshold, background=background)


def batch_loss(params, key, grid, rays, objective, settings: RenderSettings, batch_rays: int, mesh=None):
    """Objective on a random batch of training rays (sharded over ``mesh``'s devices, if any).
    Returns (total, logs)."""
    k_idx, k_jit = jax.random.split(key)
    batch = random_batch(k_idx, rays, batch_rays, mesh)
    out = render_rays(params, grid, batch["origins"], batch["directions"], k_jit, settings, randomize=True)
    total, values = evaluate(objective, out, batch, params, key)
    logs = dict(values, psnr=mse_to_psnr(values["rgb"]) if "rgb" in values else jnp.nan, **render_counts(out))
    return total, logs


def alpha_grid(field: TensoRFVM, step: float, threshold: float, chunk: int = 262144) -> OccupancyGrid:
    """TensoRF's alpha mask: alpha = 1 - exp(-sigma step) on the grid points, dilated by 1, thresholded."""
    reso = field.resolution
    pts = dense_points(field.aabb, reso).reshape(-1, 3)
    sigma = jnp.concatenate([density_at(field, pts[i:i + chunk]) for i in range(0, pts.shape[0], chunk)])
    alpha = 1.0 - jnp.exp(-sigma * step)
    mask = dilate(alpha.reshape(tuple(int(r) for r in reso)) >= threshold)
    return OccupancyGrid(mask=mask, aabb=field.aabb)


class TensoRFRun:
    """A TensoRF training run on a scene: a TrainState plus the schedule's mutable parts.

    Attributes:
        cfg, scene: the run's config and data.
        mesh: the device mesh the rays of a step are sharded over (None: one device).
        state: the TrainState (params = the field).
        grid: the current OccupancyGrid (None before the first alpha-mask update).
        density_budget, color_budget: mean evaluations per ray the renderer may use.
    """

    name = "tensorf"
    loss_fn = staticmethod(batch_loss)  # loss_fn(params, key, grid, *step_args()) -> (total, logs)

    def __init__(self, cfg: TensoRFConfig, scene: Scene):
        self.cfg, self.scene = cfg, scene
        self.mesh = method_mesh(cfg.devices, **self.ray_batches())
        table = ray_table(scene, scene.train_ids)
        self.rays = on_mesh({k: jnp.asarray(table[k]) for k in ("origins", "directions", "rgb")}, self.mesh)
        self.voxel_schedule = log_linear_voxels(cfg.n_voxel_init, cfg.n_voxel_final, len(cfg.upsample_steps))
        key = jax.random.PRNGKey(cfg.seed)
        k_field, k_state = jax.random.split(key)
        field = build_field(cfg, scene.bbox, k_field)
        self.grid = None
        self.skipped_masks = 0
        self.density_budget = math.inf
        self.color_budget = math.inf
        self.objective = self.initial_objective()  # users may add terms; events only reweight
        self._install(field, step=0, key=k_state)

    def initial_objective(self) -> dict:
        """The loss terms at step 0."""
        return build_objective(self.cfg, self.l1_weight(0))

    def ray_batches(self) -> dict:
        """Name -> size of each batch of rays a step samples (each is split over ``cfg.devices``)."""
        return {"batch_rays": self.cfg.batch_rays}

    # -- schedule ---------------------------------------------------------------------------
    @property
    def step(self) -> int:
        return int(self.state.step)

    def l1_weight(self, step: int) -> float:
        """L1 weight: the initial value until the first alpha-mask update, then the rest value."""
        first = self.cfg.alpha_mask_steps[0] if self.cfg.alpha_mask_steps else math.inf
        return self.cfg.l1_initial if step < first else self.cfg.l1_rest

    def _install(self, field, step: int, key, opt_state=None):
        """Set the field; rebuild the optimiser, the render settings and the jitted step around it."""
        cfg = self.cfg
        if opt_state is None:  # a new optimiser: its decay restarts here unless lr_upsample_reset is off
            self.decay_offset = 0 if cfg.lr_upsample_reset else step
        self.optimizer = build_optimizer(cfg, field, cfg.steps, self.decay_offset)
        if opt_state is None:
            self.state = init_state(field, self.optimizer, key, step)
        else:
            self.state = TrainState(field, opt_state, jnp.asarray(step, jnp.int32), key)
        self._train_step = make_train_step(self.loss_fn, self.optimizer)
        self._refresh_settings()

    @property
    def sample_step(self) -> float:
        """Distance between samples along a ray (the NDC bin width for NDC scenes)."""
        return self.settings.step if self.settings.sampling == "box" else 1.0 / self.settings.n_samples

    def _refresh_settings(self):
        self.settings = render_settings(self.cfg, self.state.params, self.scene, self.density_budget,
                                        self.color_budget)

    def apply_events(self):
        """Run the scheduled upsampling and alpha-mask updates due before the current step."""
        cfg, step = self.cfg, self.step
        if step in cfg.alpha_mask_steps:
            self.update_alpha_mask(shrink=step == cfg.alpha_mask_steps[0])
        if step in cfg.upsample_steps:
            stage = cfg.upsample_steps.index(step)
            field = self.state.params
            reso = resolution_from_voxels(self.voxel_schedule[stage], np.asarray(field.aabb))
            self._install(field.upsample(reso), step, self.state.key)
            if self.grid is not None:
                self._set_budgets()

    def update_alpha_mask(self, shrink: bool):
        """Recompute the occupancy grid; on the first update also shrink the box to the occupied region."""
        field = self.state.params
        grid = alpha_grid(field, self.sample_step, self.cfg.alpha_mask_threshold)
        if not bool(jnp.any(grid.mask)):
            warnings.warn(f"step {self.step}: the alpha mask would remove every sample (no density above "
                          f"{self.cfg.alpha_mask_threshold} yet); keeping the previous mask", stacklevel=2)
            self.skipped_masks += 1
            return
        self.grid = grid
        if shrink and not self.scene.ndc:
            new_aabb = np.asarray(occupied_bounds(self.grid))
            self._install(field.shrink(new_aabb), self.step, self.state.key, opt_state=None)
            self.grid = alpha_grid(self.state.params, self.sample_step, self.cfg.alpha_mask_threshold)
        self.objective = reweight(self.objective, l1=self.l1_weight(self.step))
        self._set_budgets()

    def _set_budgets(self):
        """Budgets = margin x the samples a probe batch occupies and shades (see :func:`measure_budgets`)."""
        self.density_budget, self.color_budget = measure_budgets(self.state.params, self.grid, self.rays,
                                                                 self.settings, self.cfg.budget_margin)
        self._refresh_settings()

    def grow_budgets(self, logs):
        """Raise a budget that overflowed this step (the dropped samples are counted in the logs)."""
        old = (self.density_budget, self.color_budget)
        self.density_budget, self.color_budget = grown_budgets(logs, self.cfg.batch_rays, self.cfg.budget_margin,
                                                               *old)
        if (self.density_budget, self.color_budget) != old:
            self._refresh_settings()

    # -- stepping ---------------------------------------------------------------------------
    def train_step(self) -> dict:
        """Apply due events, take one optimisation step, adapt budgets; returns float logs."""
        self.apply_events()
        self.state, self.grid = on_mesh((self.state, self.grid), self.mesh)
        self.state, logs = self._train_step(self.state, self.grid, *self.step_args())
        logs = {k: float(v) for k, v in logs.items()}
        self.grow_budgets(logs)
        return logs

    def step_objective(self) -> dict:
        """The objective the next step evaluates (its weights at this step of the schedule)."""
        return self.objective

    def step_args(self) -> tuple:
        """The arguments of ``loss_fn`` after the grid (the mesh last)."""
        return self.rays, self.step_objective(), self.settings, self.cfg.batch_rays, self.mesh

    def ray_renderer(self):
        """The run's renderer as a differentiable ``(params, origins, directions) -> outputs`` (no jitter;
        the current occupancy grid and budgets)."""
        grid, settings = self.grid, self.settings
        return lambda params, o, d: render_rays(params, grid, o, d, jax.random.PRNGKey(0), settings,
                                                randomize=False)

    def render_view(self, view: int | None = None, c2w=None, K=None) -> dict:
        """Render a scene view, or any pose c2w (4, 4) with intrinsics K (3, 3), to (H, W, ...) images."""
        H, W = self.scene.height, self.scene.width
        if view is not None:
            o, d = view_rays(self.scene, view)
        else:
            o, d = camera_rays(K, c2w, H, W, self.scene.ndc)
        out = render_image_rays(self.state.params, self.grid, o, d, self.settings, self.cfg.eval_chunk)
        return as_images(out, H, W)

    # -- checkpoints ------------------------------------------------------------------------
    def checkpoint_meta(self) -> dict:
        """What, beyond the arrays, is needed to rebuild this run's shapes and schedule state."""
        f = self.state.params
        return {"aabb": np.asarray(f.aabb).tolist(), "reso": f.resolution.tolist(),
                "grid": None if self.grid is None else {"shape": list(self.grid.mask.shape),
                                                        "aabb": np.asarray(self.grid.aabb).tolist()},
                "density_budget": finite_or_none(self.density_budget),
                "color_budget": finite_or_none(self.color_budget),
                "decay_offset": self.decay_offset, "skipped_masks": self.skipped_masks}

    def checkpoint_tree(self):
        return {"state": self.state, "grid": self.grid}

    def like_tree(self, meta: dict):
        """A pytree of the right structure and shapes to load a checkpoint with ``meta``."""
        field = build_field(self.cfg, np.asarray(meta["aabb"]), jax.random.PRNGKey(0), reso=meta["reso"])
        state = init_state(field, build_optimizer(self.cfg, field, self.cfg.steps), self.state.key)
        grid = None
        if meta["grid"] is not None:
            grid = OccupancyGrid(mask=jnp.zeros(meta["grid"]["shape"], bool), aabb=jnp.zeros((2, 3)))
        return {"state": state, "grid": grid}

    def restore(self, tree, meta: dict):
        """Adopt a loaded checkpoint."""
        state = tree["state"]
        self.density_budget = math.inf if meta["density_budget"] is None else meta["density_budget"]
        self.color_budget = math.inf if meta["color_budget"] is None else meta["color_budget"]
        self.decay_offset, self.skipped_masks = meta["decay_offset"], meta["skipped_masks"]
        self._install(state.params, int(state.step), state.key, opt_state=state.opt_state)
        self.objective = reweight(self.objective, l1=self.l1_weight(self.step))
        self.grid = tree["grid"]
