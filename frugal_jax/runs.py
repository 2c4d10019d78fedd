"""Train, evaluate and render runs: the functions behind the CLI, for notebooks too.

A run directory holds ``config.json`` (method, data and config), ``metrics.json``,
``curve.csv``, ``renders/`` (PNG), ``depth/`` (EXR), ``checkpoints/`` and ``videos/``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from . import cameras
from .data import resolve_data
from .export import export_run_mesh, run_field
from .io import RunDir, inspect_latest, load_latest, write_png, write_video
from .io.rundir import read_json
from .methods import get_method
from .losses.plugins import build_terms, term_spec
from .metrics import cost_of
from .render.volume import render_rays
from .settings import split_term_settings
from .train.custom import add_rays, add_terms
from .train.evaluate import evaluate_views, write_renders
from .train.loop import TOTALS, fit


def model_size(params) -> tuple[int, int]:
    """(number of parameters, bytes) of the array leaves of a field."""
    leaves = jax.tree_util.tree_leaves(eqx.filter(params, eqx.is_inexact_array))
    return int(sum(l.size for l in leaves)), int(sum(l.size * l.dtype.itemsize for l in leaves))


def render_flops_per_pixel(run) -> float:
    """XLA's FLOP count of one jitted render chunk (with the budgets the run renders views with) divided
    by its rays.

    A run with ``flops_per_pixel()`` counts itself. A run with ``render_field()`` (WavePlanes: its
    decoded planes, computed once per image) is counted on that field; dynamic runs render at the
    rays' capture times.
    """
    if hasattr(run, "flops_per_pixel"):  # runs with their own renderer (the transient / surface methods)
        return run.flops_per_pixel()
    n = run.cfg.eval_chunk
    o = np.asarray(run.rays["origins"][:n])
    d = np.asarray(run.rays["directions"][:n])
    t = np.asarray(run.rays["times"][:n]) if "times" in run.rays else None
    field = run_field(run)
    settings = run.view_settings() if hasattr(run, "view_settings") else run.settings
    fn = lambda f, g, o, d, t: render_rays(f, g, o, d, jax.random.PRNGKey(0), settings, randomize=False,
                                           times=t)["rgb"]
    return cost_of(fn, field, run.grid, o, d, t)["flops"] / n


def final_metrics(run, rundir: RunDir, train_info: dict) -> dict:
    """Evaluate every test view, write renders and depth, and return metrics.json's content."""
    views = list(run.scene.test_ids)
    ev = evaluate_views(run, views)
    write_renders(rundir, views, ev["renders"])
    if hasattr(run, "extra_renders"):  # e.g. FrugalNeRF's depth at every scale
        run.extra_renders(rundir, views)
    n_params, n_bytes = model_size(run.state.params)
    metrics = {"method": run.name, "psnr": ev["psnr"], "ssim": ev["ssim"], "lpips": ev["lpips"],
               "depth_l1": ev["depth_l1"],
               "train_seconds": train_info.get("train_seconds"), "steps": run.step,
               "flops_per_pixel": render_flops_per_pixel(run), "samples_per_ray": ev["samples_per_ray"],
               "color_evals_per_ray": ev["color_evals_per_ray"], "n_params": n_params, "model_bytes": n_bytes,
               "per_view_psnr": ev["per_view_psnr"], "test_views": [int(v) for v in views]}
    if ev["masked_psnr"] is not None:  # object masks (DTU protocol): scores on the object only
        metrics.update(masked_psnr=ev["masked_psnr"], masked_ssim=ev["masked_ssim"])
    if hasattr(run, "extra_metrics"):  # e.g. WavePlanes' compressed model and its PSNR
        metrics.update(run.extra_metrics(rundir, views))
    metrics.update({k: v for k, v in train_info.items() if k != "train_seconds"})
    if ev["lpips"] is None:
        metrics["lpips_note"] = ev["lpips_note"]
    if ev["depth_l1"] is None:
        metrics["depth_l1_note"] = "no ground-truth depth in this scene (or NDC scene)"
    return metrics


#: entries of a run's request that are not config settings: the user's loss terms and per-ray arrays
USER_ENTRIES = ("terms", "python_terms", "rays")


def _build(method: str, data: str, data_args: dict, request: dict):
    config_cls, run_cls = get_method(method)
    scene = resolve_data(data, **data_args)
    config, _ = split_term_settings({k: v for k, v in request.items() if k not in USER_ENTRIES})
    config = {k: tuple(v) if isinstance(v, list) else v for k, v in config.items()}  # JSON lists -> tuples
    return run_cls(config_cls.for_scene(scene, **config), scene)


def add_user_parts(run, terms: dict, settings: dict, rays=None) -> None:
    """Add the user's loss terms (objects, or ``module:Class`` specs built with ``settings``, name ->
    {field: value}) and per-ray arrays (:func:`frugal_jax.train.custom.add_rays`) to ``run``."""
    own = sorted(set(settings) & set(run.objective) - set(terms))
    if own:
        raise ValueError(f"{own}: the {run.name} objective's own terms are weighted by its config (and its "
                         "schedule); --set <term>.<field> sets a term added with --loss")
    specs, objects = _split_terms(terms)
    add_terms(run, build_terms(specs, settings, objects))
    if rays is not None:
        add_rays(run, rays)


def train(method: str, data: str, out: str | Path, *, views: int | None = None, steps: int | None = None,
          seed: int = 0, scene_seed: int = 0, width: int = 100, height: int = 100, preset: str = "paper",
          overrides: dict | None = None,
          protocol: str | None = None, bounds=None, resume: bool = False,
          overwrite: bool = False, progress: bool = True, eval_every: int = 0, ckpt_every: int = 1000,
          stop_after: int | None = None, terms: dict | None = None, rays=None) -> dict:
    """Train ``method`` on ``data`` (a folder or a built-in scene name) into run directory ``out``.

    ``seed`` seeds the initialisation and ray sampling; ``scene_seed`` the layout of a built-in scene
    (ignored for folders), so runs that differ in ``seed`` train on the same scene.
    ``protocol`` names a few-shot split of the data (``"dtu"``: DTU's train/test ids); ``bounds``
    gives (near, far) to data that records none (RE10K).

    ``terms`` adds the user's loss terms to the method's objective: name -> a term object (see
    :mod:`frugal_jax.losses.terms`) or a ``"module:Class"`` spec, whose fields are set by
    ``overrides`` entries ``"<name>.<field>": value``. ``rays`` adds per-ray arrays to the ray table that
    every batch samples (:func:`frugal_jax.train.custom.add_rays`). Both are recorded in
    ``config.json``; a resumed run rebuilds spec terms itself, and needs term objects and arrays given
    in Python passed again.

    Returns:
        the metrics written to ``metrics.json``.
    """
    terms = dict(terms or {})
    request = {"steps": steps, "preset": preset, **dict(overrides or {}), "seed": seed}
    request.update(_user_request(terms, rays))
    data_args = {"views": views, "width": width, "height": height, "seed": scene_seed}
    if protocol is not None:  # a named few-shot split (DTU's)
        data_args["protocol"] = protocol
    if bounds is not None:
        data_args["bounds"] = [float(b) for b in bounds]
    if resume and (Path(out) / "config.json").is_file():
        saved = read_json(Path(out) / "config.json")
        if saved["method"] != method:
            raise ValueError(f"{out}: holds a {saved['method']} run, not {method}")
        data, data_args = saved["data"], saved["data_args"]
        request = _resumed_request(out, saved["request"], terms, rays)
        terms = {**request.get("terms", {}), **terms}
    run = _build(method, data, data_args, request)
    add_user_parts(run, terms, split_term_settings(request)[1], rays)
    config = {"method": method, "data": str(data), "data_args": data_args, "request": request,
              "config": dataclasses.asdict(run.cfg)}
    rundir = RunDir.create(out, resume=resume, overwrite=overwrite, config=config)
    info = fit(run, rundir, run.cfg.steps, eval_every=eval_every, ckpt_every=ckpt_every, progress=progress,
               stop_after=stop_after)
    metrics = final_metrics(run, rundir, info)
    rundir.write_metrics(metrics)
    return metrics


def _user_request(terms: dict, rays) -> dict:
    """What config.json records of the user's terms and arrays: the specs, the classes of the objects
    given in Python, and the arrays' names (None for arrays made by a function of the ray table)."""
    out = {}
    specs, objects = _split_terms(terms)
    if specs:
        out["terms"] = specs
    if objects:
        out["python_terms"] = {n: term_spec(t) for n, t in objects.items()}
    if rays is not None:
        out["rays"] = None if callable(rays) else sorted(rays)
    return out


def _split_terms(terms: dict) -> tuple[dict, dict]:
    """(terms named by ``module:Class`` specs, terms given as objects)."""
    specs = {n: t for n, t in terms.items() if isinstance(t, str)}
    return specs, {n: t for n, t in terms.items() if n not in specs}


def _resumed_request(out, saved: dict, terms: dict, rays) -> dict:
    """The saved request of a run being resumed, checked against the Python terms and arrays given again."""
    missing = sorted(set(saved.get("python_terms", {})) - set(terms))
    if missing:
        raise ValueError(f"{out}: the run was trained with loss terms given in Python, {missing}; pass them "
                         "again (terms=...) to resume it")
    if "rays" in saved and rays is None:
        raise ValueError(f"{out}: the run was trained with per-ray arrays given in Python; pass them again "
                         "(rays=...) to resume it")
    return saved


def open_run(run_dir: str | Path):
    """Rebuild a run from its directory and its newest good checkpoint. Returns (run, RunDir)."""
    run_dir = Path(run_dir)
    config_path = run_dir / "config.json"
    if not config_path.is_file():
        raise FileNotFoundError(f"{run_dir}: not a run directory (no config.json)")
    saved = read_json(config_path)
    run = _build(saved["method"], saved["data"], saved["data_args"], saved["request"])
    folder = run_dir / "checkpoints"
    header = inspect_latest(folder)  # the newest good one: ckpt.eqx, else ckpt.prev.eqx
    tree, _, meta = load_latest(folder, run.like_tree(header["meta"]))
    run.restore(tree, meta)
    return run, RunDir(run_dir, resumed=True)


#: what metrics.json says of the training itself, kept when a run is evaluated again
TRAINING_KEYS = (*TOTALS, "train_density_overflow", "train_color_overflow")


def evaluate(run_dir: str | Path) -> dict:
    """Recompute a run's metrics from its checkpoint and rewrite metrics.json (training time kept)."""
    run, rundir = open_run(run_dir)
    old = read_json(rundir.path / "metrics.json") if (rundir.path / "metrics.json").is_file() else {}
    keep = {k: old[k] for k in TRAINING_KEYS if k in old}
    metrics = final_metrics(run, rundir, keep)
    rundir.write_metrics(metrics)
    return metrics


def render(run_dir: str | Path, trajectory: str = "spiral", frames: int = 60, fps: int = 24,
           time: float | None = None) -> Path:
    """Render a trajectory of a run to PNGs and an mp4 in ``videos/``.

    Args:
        run_dir: the run directory.
        trajectory: "test" (the test views), "spiral" (around the training cameras) or, for dynamic
            runs, "time" (the first test camera, held still while time runs from 0 to 1).
        frames: number of frames. fps: video frame rate.
        time: dynamic runs: render every frame at this time in [0, 1]; by default "spiral" sweeps time
            from 0 to 1 along the path and "test" uses each view's capture time.
    """
    run, rundir = open_run(run_dir)
    scene = run.scene
    dynamic = getattr(run, "dynamic", False)
    if time is not None and not dynamic:
        raise ValueError(f"{run_dir}: --time is for dynamic runs (waveplanes, kplanes on a scene with times)")
    if time is not None and not 0.0 <= time <= 1.0:
        raise ValueError(f"time must be in [0, 1], got {time}")
    sweep = np.linspace(0.0, 1.0, frames) if time is None else np.full(frames, time)
    at = (lambda i: {"time": float(sweep[i])}) if dynamic else (lambda i: {})
    name = trajectory if time is None else f"{trajectory}_t{time:.3f}"
    if trajectory == "test":
        views = [int(v) for v in scene.test_ids[:frames]]
        images = [run.render_view(v, **({} if time is None else {"time": time}))["rgb"] for v in views]
    elif trajectory == "time":
        if not dynamic:
            raise ValueError(f"{run_dir}: the 'time' trajectory needs a dynamic run")
        v = int(scene.test_ids[0])
        K, c2w = scene.intrinsics[v], scene.c2w[v]
        images = [run.render_view(c2w=c2w, K=K, **at(i))["rgb"] for i in range(frames)]
    elif trajectory == "spiral":
        train = scene.c2w[scene.train_ids]
        if scene.ndc:
            poses = cameras.spiral_poses(train, scene.near, scene.far, n_frames=frames)
        else:
            radius = float(np.mean(np.linalg.norm(train[:, :3, 3], axis=-1)))
            centre = train[:, :3, 3].mean(0)
            up = -cameras.average_pose(train)[:3, 1]
            poses = np.stack([cameras.look_at(p, np.zeros(3), up=up)
                              for p in _orbit(radius, centre, frames, up)])
        K = scene.intrinsics[scene.train_ids[0]]
        images = [run.render_view(c2w=p, K=K, **at(i))["rgb"] for i, p in enumerate(poses)]
    else:
        raise ValueError(f"unknown trajectory {trajectory!r}; use 'test', 'spiral' or 'time'")
    for i, img in enumerate(images):
        write_png(rundir.file("videos", name, f"{i:04d}.png"), np.clip(img, 0, 1))
    video = rundir.file("videos", f"{name}.mp4")
    write_video(video, [np.clip(img, 0, 1) for img in images], fps=fps)
    return video


def export_mesh(run_dir: str | Path, formats=("ply",), lods=(0,), resolution: int | None = None,
                time: float | None = None, decimate_target: int | None = None, level: float | None = None,
                progress: bool = True) -> dict:
    """Mesh the run in ``run_dir`` (from its newest checkpoint) into ``<run_dir>/mesh/``
    (:func:`frugal_jax.export.export_run_mesh`)."""
    run, rundir = open_run(run_dir)
    return export_run_mesh(run, rundir.path / "mesh", formats, lods, resolution, time, decimate_target, level,
                           progress)


def _orbit(radius: float, centre, frames: int, up):
    """Camera centres on a circle of the given radius around ``up`` at the cameras' mean elevation."""
    up = up / np.linalg.norm(up)
    height = float(centre @ up)
    a = np.cross(up, [1.0, 0, 0] if abs(up[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    r = np.sqrt(max(radius ** 2 - height ** 2, 1e-6))
    th = np.linspace(0, 2 * np.pi, frames, endpoint=False)
    return [height * up + r * (np.cos(t) * a + np.sin(t) * b) for t in th]


SUMMARY_KEYS = ("method", "psnr", "ssim", "lpips", "train_seconds", "compile_seconds", "steps", "flops_per_pixel",
                "samples_per_ray", "model_bytes")


def summarise(run_dirs) -> list[dict]:
    """One row per finished run: its directory and the main metrics of its ``metrics.json``."""
    rows = []
    for d in run_dirs:
        path = Path(d) / "metrics.json"
        if not path.is_file():
            raise FileNotFoundError(f"{d}: no metrics.json (not a finished run)")
        m = read_json(path)
        rows.append({"run": str(d), **{k: m.get(k) for k in SUMMARY_KEYS}})
    return rows


def summary_markdown(rows: list[dict]) -> str:
    """A Markdown table of :func:`summarise` rows, with PSNR and time relative to the first row (the
    seconds spent compiling are part of the training seconds; "-" for runs trained before they were
    recorded)."""
    head = ("| run | method | PSNR | SSIM | LPIPS | train s | of which compiling | dPSNR | time x | MFLOPs/px | "
            "samples/ray | MB |")
    lines = [head, "|" + "---|" * 12]
    first = rows[0]
    f = lambda v, spec: "-" if v is None else format(v, spec)
    for r in rows:
        lines.append(f"| {r['run']} | {r['method']} | {f(r['psnr'], '.2f')} | {f(r['ssim'], '.3f')} | "
                     f"{f(r['lpips'], '.3f')} | {f(r['train_seconds'], '.0f')} | {f(r['compile_seconds'], '.0f')} | "
                     f"{f(r['psnr'] - first['psnr'], '+.2f')} | {f(r['train_seconds'] / first['train_seconds'], '.2f')} | "
                     f"{f(r['flops_per_pixel'] / 1e6, '.2f')} | {f(r['samples_per_ray'], '.1f')} | "
                     f"{f(r['model_bytes'] / 2 ** 20, '.2f')} |")
    return "\n".join(lines) + "\n"


def pareto_front(cost, quality) -> np.ndarray:
    """Indices of the points no other point beats: none has lower-or-equal cost and higher-or-equal
    quality with one of them strict. Sorted by cost."""
    cost, quality = np.asarray(cost, float), np.asarray(quality, float)
    keep = [i for i in range(len(cost))
            if not np.any((cost <= cost[i]) & (quality >= quality[i]) & ((cost < cost[i]) | (quality > quality[i])))]
    return np.asarray(sorted(keep, key=lambda i: (cost[i], -quality[i])), dtype=int)


def pareto_plot(rows: list[dict], path: str | Path) -> Path:
    """PSNR against training seconds and against model bytes, Pareto fronts drawn, one label per run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = [r for r in rows if r["psnr"] is not None]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in ((axes[0], "train_seconds", "training seconds"), (axes[1], "model_bytes", "model MB")):
        scale = 2 ** 20 if key == "model_bytes" else 1.0
        x = np.array([r[key] / scale for r in rows])
        y = np.array([r["psnr"] for r in rows])
        ax.scatter(x, y)
        for xi, yi, r in zip(x, y, rows):
            ax.annotate(Path(r["run"]).name, (xi, yi), fontsize=7, xytext=(3, 3), textcoords="offset points")
        front = pareto_front(x, y)
        ax.step(x[front], y[front], where="post", color="C1", label="Pareto front")
        ax.set_xlabel(label)
        ax.set_ylabel("test PSNR (dB)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
