"""TensoRF (Chen et al., ECCV 2022): the VM radiance field trained on posed images.

The config's defaults are the TensoRF code's Blender settings (``configs/lego.txt``);
:meth:`TensoRFConfig.for_scene` picks its LLFF settings for NDC scenes and rescales
the event schedule to the requested number of steps. :class:`TensoRFRun` owns the
mutable parts of a run (grid growth, alpha mask, budgets) around a pure jitted step.

The step is compiled once per run where it can be, and twice where a second program pays for
itself: the grid is allocated at its final size and grows in place
(:mod:`frugal_jax.fields.tensorf`), the alpha mask is a padded grid of fixed shape (all of the box
until the first update), box sampling takes its step from the field's voxel (traced), and the
learning-rate decay restarts through the optimiser state. Two events change the program, each
at most once: on a bounded scene the first alpha mask shrinks the box, which reallocates the
grid for the new box; and sample budgets (static shapes) are adopted only when they skip at
least ``min_skip`` of the colour evaluations. Budgets then sit on a ladder and only rise
(:func:`frugal_jax.render.images.on_ladder`). Rendering a view sizes its own budgets.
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
from ..render.images import as_images, finite_or_none, grown_budgets, measure_budgets, on_ladder, render_image_rays
from ..render.occupancy import OccupancyGrid, density_at, dilate, occupied_bounds, padded_points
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
    min_skip: float = 0.5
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


def build_field(cfg: TensoRFConfig, aabb, key, reso=None, capacity=None) -> TensoRFVM:
    """The VM field over ``aabb`` on ``reso`` (3,) grid points (default: ``cfg.n_voxel_init`` voxels), its
    arrays sized for ``capacity`` (3,) points (default: ``cfg.n_voxel_final`` voxels, the grid it grows to)."""
    reso = resolution_from_voxels(cfg.n_voxel_init, aabb) if reso is None else np.asarray(reso)
    capacity = final_resolution(cfg, aabb) if capacity is None else np.asarray(capacity)
    return TensoRFVM(aabb, reso, key=key, capacity=np.maximum(capacity, reso),
                     density_components=cfg.density_components, app_components=cfg.app_components,
                     app_dim=cfg.app_dim, view_pe=cfg.view_pe, feat_pe=cfg.feat_pe, mlp_width=cfg.mlp_width,
                     density_shift=cfg.density_shift, distance_scale=cfg.distance_scale,
                     density_activation=cfg.density_activation)


def final_resolution(cfg: TensoRFConfig, aabb) -> np.ndarray:
    """(3,) grid points of the final grid over ``aabb`` (``cfg.n_voxel_final`` voxels, at least the initial)."""
    return np.maximum(resolution_from_voxels(cfg.n_voxel_final, np.asarray(aabb)),
                      resolution_from_voxels(cfg.n_voxel_init, np.asarray(aabb)))


def build_objective(cfg: TensoRFConfig, l1_weight: float) -> dict:
    """Photometric MSE, density L1 and (LLFF) TV terms."""
    return {"rgb": Photometric(), **vm_regularisers(l1_weight, cfg.tv_density, cfg.tv_app)}


def param_labels(field: TensoRFVM):
    """Optimiser group per trained leaf: 'grid' (planes, lines), 'net' (basis, MLP), 'frozen' (aabb)."""
    labels = jax.tree_util.tree_map(lambda _: "net", eqx.filter(field, eqx.is_inexact_array))
    grids = lambda f: (f.density_planes, f.density_lines, f.app_planes, f.app_lines)
    labels = eqx.tree_at(grids, labels, replace_fn=lambda sub: jax.tree_util.tree_map(lambda _: "grid", sub))
    return eqx.tree_at(lambda f: f.aabb, labels, "frozen")


def build_optimizer(cfg: TensoRFConfig, field: TensoRFVM, decay_steps: int) -> optax.GradientTransformation:
    """Adam(0.9, 0.99) with TensoRF's two learning rates, decayed by lr_decay_ratio over decay_steps.

    The decay follows the count of the optimiser state's learning-rate schedule: a fresh state
    starts it again (TensoRF's ``lr_upsample_reset``), :func:`decay_from` sets it to go on from a step.
    Each group is updated as one flat vector (the same numbers; XLA compiles one update, not one per leaf).
    """
    def adam(lr):
        return optax.flatten(optax.adam(exponential_decay(lr, decay_steps, cfg.lr_decay_ratio), b1=0.9, b2=0.99))
    return optax.multi_transform({"grid": adam(cfg.lr_grid), "net": adam(cfg.lr_net), "frozen": optax.set_to_zero()},
                                 param_labels(field))


def decay_from(opt_state, step: int):
    """``opt_state`` with its learning-rate schedules counting from ``step`` (Adam's own moments and bias
    correction untouched)."""
    is_schedule = lambda x: isinstance(x, optax.ScaleByScheduleState)
    return jax.tree_util.tree_map(
        lambda x: x._replace(count=jnp.asarray(step, x.count.dtype)) if is_schedule(x) else x, opt_state,
        is_leaf=is_schedule)


def render_settings(cfg: TensoRFConfig, aabb, reso, scene: Scene, density_budget: float,
                    color_budget: float) -> RenderSettings:
    """Sampling for a grid of ``reso`` (3,) points over ``aabb``: NDC bins, or (box) a step of step_ratio x
    the field's mean voxel, taken from the field as it renders, with enough samples for ``reso``."""
    background = None if scene.background is None else tuple(float(c) for c in scene.background)
    if scene.ndc:
        return RenderSettings(n_samples=cfg.ndc_samples, near=0.0, far=1.0, sampling="stratified",
                              density_budget=density_budget, color_budget=color_budget,
                              weight_threshold=cfg.weight_threshold, background=background)
    aabb = np.asarray(aabb, dtype=np.float64)
    step = float(np.mean((aabb[1] - aabb[0]) / (np.asarray(reso) - 1)) * cfg.step_ratio)
    n = min(cfg.max_samples, int(np.linalg.norm(aabb[1] - aabb[0]) / step) + 1)
    return RenderSettings(n_samples=n, near=float(scene.near), far=float(scene.far), sampling="box", step=step,
                          step_ratio=cfg.step_ratio, density_budget=density_budget, color_budget=color_budget,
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
    """TensoRF's alpha mask: alpha = 1 - exp(-sigma step) on the grid points, dilated by 1, thresholded.

    The mask has the field's capacity shape and marks its points in use (a padded grid): a later
    mask at a finer resolution has the same shapes.
    """
    capacity = field.capacity
    pts, in_use = padded_points(field.aabb, field.reso, capacity)
    pts = pts.reshape(-1, 3)
    sigma = jnp.concatenate([density_at(field, pts[i:i + chunk]) for i in range(0, pts.shape[0], chunk)])
    alpha = 1.0 - jnp.exp(-sigma * step)
    mask = (alpha.reshape(tuple(int(c) for c in capacity)) >= threshold) & in_use
    return OccupancyGrid(mask=dilate(mask) & in_use, aabb=field.aabb, shape=field.reso, outside=jnp.asarray(False))


def full_grid(field: TensoRFVM) -> OccupancyGrid:
    """The padded occupancy grid that skips nothing, in the box or out of it (before the first alpha mask)."""
    _, in_use = padded_points(field.aabb, field.reso, field.capacity)
    return OccupancyGrid(mask=in_use, aabb=field.aabb, shape=field.reso, outside=jnp.asarray(True))


class TensoRFRun:
    """A TensoRF training run on a scene: a TrainState plus the schedule's mutable parts.

    Attributes:
        cfg, scene: the run's config and data.
        mesh: the device mesh the rays of a step are sharded over (None: one device).
        state: the TrainState (params = the field, allocated at its final size).
        grid: the current OccupancyGrid (all of the box before the first alpha-mask update).
        masked: whether an alpha mask has been computed.
        density_budget, color_budget: mean evaluations per training ray the renderer may use (infinite
            until they would skip ``cfg.min_skip`` of the shading; then on the ladder of
            :func:`~frugal_jax.render.images.on_ladder`, and they only rise).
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
        self.grid, self.masked = full_grid(field), False
        self.skipped_masks = 0
        self.density_budget = math.inf
        self.color_budget = math.inf
        self._view_settings = (None, None)  # (step, settings) views last rendered with
        self.objective = self.initial_objective()  # users may add terms; events only reweight
        self.optimizer = build_optimizer(cfg, field, cfg.steps)  # one optimiser and one step for the run
        self._train_step = make_train_step(self.loss_fn, self.optimizer)
        self._adopt(field, step=0, key=k_state)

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

    def _adopt(self, field, step: int, key):
        """Set a new field (grown or cropped) with a fresh optimiser state: Adam's moments restart, and the
        learning-rate decay restarts too unless lr_upsample_reset is off (then it goes on from ``step``)."""
        self.decay_offset = 0 if self.cfg.lr_upsample_reset else step
        state = init_state(field, self.optimizer, key, step)
        self.state = TrainState(field, decay_from(state.opt_state, self.decay_offset), state.step, key)
        self._refresh_settings()

    @property
    def sample_step(self) -> float:
        """Distance between samples along a ray now (the NDC bin width for NDC scenes)."""
        if self.settings.sampling != "box":
            return 1.0 / self.settings.n_samples
        return float(self.settings.step_ratio * self.state.params.voxel_size())

    def _sampled_resolution(self) -> np.ndarray:
        """The finest grid the sample count must serve until the program changes: the final grid once the
        alpha mask is on, before it the grid the schedule reaches by the first mask."""
        field = self.state.params
        if self.masked:
            return field.capacity
        first = self.cfg.alpha_mask_steps[0] if self.cfg.alpha_mask_steps else math.inf
        stages = [k for k, s in enumerate(self.cfg.upsample_steps) if s < first]
        planned = self._scheduled_resolution(stages[-1]) if stages else field.resolution
        return np.maximum(planned, field.resolution)

    def _scheduled_resolution(self, stage: int) -> np.ndarray:
        field = self.state.params
        reso = resolution_from_voxels(self.voxel_schedule[stage], np.asarray(field.aabb))
        return np.minimum(reso, field.capacity)

    def _refresh_settings(self):
        field = self.state.params
        self.settings = render_settings(self.cfg, field.aabb, self._sampled_resolution(), self.scene,
                                        self.density_budget, self.color_budget)

    def apply_events(self):
        """Run the scheduled upsampling and alpha-mask updates due before the current step."""
        cfg, step = self.cfg, self.step
        if step in cfg.alpha_mask_steps:
            self.update_alpha_mask(shrink=step == cfg.alpha_mask_steps[0])
        if step in cfg.upsample_steps:
            field = self.state.params
            self._adopt(field.upsample(self._scheduled_resolution(cfg.upsample_steps.index(step))), step,
                        self.state.key)
            if self.masked:
                self._set_budgets()

    def update_alpha_mask(self, shrink: bool):
        """Recompute the occupancy grid; on the first update also shrink the box to the occupied region
        (the grid is reallocated for the final resolution over the new box)."""
        field = self.state.params
        grid = alpha_grid(field, self.sample_step, self.cfg.alpha_mask_threshold)
        if not bool(jnp.any(grid.mask)):
            warnings.warn(f"step {self.step}: the alpha mask would remove every sample (no density above "
                          f"{self.cfg.alpha_mask_threshold} yet); keeping the previous mask", stacklevel=2)
            self.skipped_masks += 1
            return
        self.grid, self.masked = grid, True
        if shrink and not self.scene.ndc:
            new_aabb = np.asarray(occupied_bounds(self.grid))
            field = field.shrink(new_aabb)
            self._adopt(field.shrink(field.aabb, capacity=final_resolution(self.cfg, field.aabb)), self.step,
                        self.state.key)
            self.grid = alpha_grid(self.state.params, self.sample_step, self.cfg.alpha_mask_threshold)
            shrunk = True  # the program changes anyway: budgets come free
        else:
            shrunk = False
        self.objective = reweight(self.objective, l1=self.l1_weight(self.step))
        self._refresh_settings()
        self._set_budgets(always=shrunk)

    def _set_budgets(self, always: bool = False):
        """Budgets = margin x the samples a probe batch occupies and shades (see :func:`measure_budgets`),
        measured on the final grid's sampling (so that growing the grid does not overflow them), raised to
        the ladder and never lowered; adopted only once they skip ``cfg.min_skip`` of the colour evaluations
        (measured here: a second program paid for itself on FrugalNeRF's demo, which shades 1 sample in 5, and
        not on TensoRF's, which shades 3 in 4)."""
        field = self.state.params
        if self.settings.sampling == "box" and np.any(field.resolution < field.capacity):
            field = field.upsample(field.capacity)  # a probe only: what the final grid will sample
        density, color = measure_budgets(field, self.grid, self.rays, self.settings, self.cfg.budget_margin)
        n = self.settings.n_samples
        unpaid = color > n * (1.0 - self.cfg.min_skip)  # shading (the MLP) is the dear part of a sample
        if math.isinf(self.density_budget) and unpaid and not always:
            return  # a second program would cost more than the evaluations it skips
        self._raise_budgets(density, color)

    def _raise_budgets(self, density: float, color: float):
        n = self.cfg.batch_rays
        old = (self.density_budget, self.color_budget)
        floor = lambda b: 0.0 if math.isinf(b) else b
        self.density_budget = on_ladder(density, n, floor(self.density_budget))
        self.color_budget = on_ladder(color, n, floor(self.color_budget))
        if (self.density_budget, self.color_budget) != old:
            self._refresh_settings()

    def grow_budgets(self, logs):
        """Raise a budget that overflowed this step (the dropped samples are counted in the logs)."""
        if logs["density_overflow"] > 0 or logs["color_overflow"] > 0:  # never without budgets
            self._raise_budgets(*grown_budgets(logs, self.cfg.batch_rays, self.cfg.budget_margin,
                                               self.density_budget, self.color_budget))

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
        out = render_image_rays(self.state.params, self.grid, o, d, self.view_settings(), self.cfg.eval_chunk)
        return as_images(out, H, W)

    def view_settings(self) -> RenderSettings:
        """The settings views render with: budgets measured on the field as it is now, once there is an
        alpha mask (the training budgets only rise; a chunk that overflows these renders again with
        larger ones, so they need no room for growth)."""
        if not self.masked:
            return self.settings
        if self._view_settings[0] != self.step:
            density, color = measure_budgets(self.state.params, self.grid, self.rays, self.settings,
                                             self.cfg.budget_margin)
            chunk = self.cfg.eval_chunk
            self._view_settings = (self.step, dataclasses.replace(
                self.settings, density_budget=on_ladder(density, chunk), color_budget=on_ladder(color, chunk)))
        return self._view_settings[1]

    # -- checkpoints ------------------------------------------------------------------------
    def checkpoint_meta(self) -> dict:
        """What, beyond the arrays, is needed to rebuild this run's shapes and schedule state."""
        f = self.state.params
        return {"aabb": np.asarray(f.aabb).tolist(), "reso": f.resolution.tolist(), "capacity": f.capacity.tolist(),
                "grid": {"shape": list(self.grid.mask.shape), "aabb": np.asarray(self.grid.aabb).tolist()},
                "masked": self.masked,
                "density_budget": finite_or_none(self.density_budget),
                "color_budget": finite_or_none(self.color_budget),
                "decay_offset": self.decay_offset, "skipped_masks": self.skipped_masks}

    def checkpoint_tree(self):
        return {"state": self.state, "grid": self.grid}

    def like_tree(self, meta: dict):
        """A pytree of the right structure and shapes to load a checkpoint with ``meta``."""
        field = build_field(self.cfg, np.asarray(meta["aabb"]), jax.random.PRNGKey(0), reso=meta["reso"],
                            capacity=meta.get("capacity", meta["reso"]))
        state = init_state(field, self.optimizer, self.state.key)
        grid = OccupancyGrid(mask=jnp.zeros(meta["grid"]["shape"], bool), aabb=jnp.zeros((2, 3)),
                             shape=jnp.zeros(3, jnp.int32), outside=jnp.asarray(False))
        return {"state": state, "grid": grid}

    def restore(self, tree, meta: dict):
        """Adopt a loaded checkpoint."""
        state = tree["state"]
        self.density_budget = math.inf if meta["density_budget"] is None else meta["density_budget"]
        self.color_budget = math.inf if meta["color_budget"] is None else meta["color_budget"]
        self.decay_offset, self.skipped_masks = meta["decay_offset"], meta["skipped_masks"]
        self.state = state
        self.grid, self.masked = tree["grid"], meta["masked"]
        self.objective = reweight(self.objective, l1=self.l1_weight(self.step))
        self._refresh_settings()
