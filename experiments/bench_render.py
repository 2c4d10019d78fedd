"""Benchmark TensoRF on the built-in ``object`` scene: test PSNR against training time, and rendering cost.

Trains the ``make demo`` run (64x64, preset "fast", 300 steps), recording test PSNR on
3 test views every 50 steps, then renders the test views with the trained field three ways:

    (a) occupancy grid + compaction to the run's budgets (how the run renders),
    (b) no occupancy grid, full budgets: the field evaluates every sample slot of every ray,
    (c) occupancy grid, full budgets: skipped samples are masked but still evaluated.

Timings are medians of repeated passes after a warm-up pass that compiles; the passes of
(a), (b) and (c) are interleaved so that load on the machine affects them alike. FLOPs
per pixel come from XLA's cost analysis of the jitted render chunk; achieved GFLOP/s are
set against the measured float32 matmul rate of this machine.

Usage::

    .venv/bin/python experiments/bench_render.py [--quick] [--out experiments/results]

Writes ``bench_render.md``, ``bench_render.csv`` and ``bench_render.png`` into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from frugal_jax.data import resolve_data
from frugal_jax.methods.tensorf import TensoRFConfig, TensoRFRun
from frugal_jax.render.images import render_image_rays
from frugal_jax.metrics import cost_of, psnr
from frugal_jax.render.volume import render_rays
from frugal_jax.train.rays import view_rays

SIZE = 64
CURVE_VIEWS = 3

#: (steps, eval_every, timing repeats, views in the three-way comparison, matmul repeats)
PLANS = {"full": (300, 50, 5, 4, 10), "quick": (60, 20, 2, 1, 3)}


@dataclasses.dataclass(frozen=True)
class Mode:
    """One way of rendering the trained field."""

    key: str
    label: str
    grid: object
    settings: object


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: fewer steps, repeats and views")
    parser.add_argument("--out", default="experiments/results", help="folder for the .md, .csv and .png")
    return parser.parse_args(argv)


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what ``platform`` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_facts() -> dict:
    """CPU count and model, load, Python/JAX versions and the backend the numbers were taken on."""
    return {"cpus": os.cpu_count(), "cpu_model": cpu_model(), "load_average_1min": round(os.getloadavg()[0], 2),
            "python": platform.python_version(), "jax": jax.__version__, "backend": jax.default_backend()}


def matmul_peak(repeats: int, n: int = 2048) -> float:
    """Median GFLOP/s of a jitted float32 (n, n) @ (n, n) matmul, counted as 2 n^3 FLOPs."""
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
    matmul = jax.jit(jnp.matmul)
    matmul(a, b).block_until_ready()
    seconds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        matmul(a, b).block_until_ready()
        seconds.append(time.perf_counter() - t0)
    return 2 * n ** 3 / statistics.median(seconds) / 1e9


def mean_psnr(run, views) -> float:
    """Mean PSNR of the run's renders of ``views`` against the ground truth."""
    return float(np.mean([float(psnr(run.render_view(int(v))["rgb"], run.scene.images[v])) for v in views]))


def train_with_curve(scene, steps: int, eval_every: int):
    """Train the demo run, timing only the training steps (compilation included, evaluation not).

    Returns:
        the trained TensoRFRun and the curve: dicts of step, seconds, train_psnr, test_psnr.
    """
    run = TensoRFRun(TensoRFConfig.for_scene(scene, steps, preset="fast"), scene)
    views = list(scene.test_ids[:CURVE_VIEWS])
    seconds, curve = 0.0, []
    while run.step < steps:
        t0 = time.perf_counter()
        logs = run.train_step()
        seconds += time.perf_counter() - t0
        if run.step % eval_every == 0 or run.step == steps:
            curve.append({"step": run.step, "seconds": seconds, "train_psnr": logs["psnr"],
                          "test_psnr": mean_psnr(run, views)})
            print(f"step {run.step:4d}  {seconds:7.1f} s  test PSNR {curve[-1]['test_psnr']:.2f} dB", flush=True)
    return run, curve


def render_pass(run, mode: Mode, rays) -> dict:
    """Render every view's rays with ``mode``: the rgb images and the evaluated sample counts."""
    field, chunk = run.state.params, run.cfg.eval_chunk
    images, density, color = [], 0, 0
    for o, d in rays:
        out = render_image_rays(field, mode.grid, o, d, mode.settings, chunk)
        images.append(out["rgb"])
        density += out["density_evals"]
        color += out["color_evals"]
    return {"images": images, "density_evals": density, "color_evals": color}


def timed_passes(run, modes, rays, repeats: int) -> dict:
    """Warm up each mode with one pass, then time ``repeats`` interleaved passes of all modes.

    Returns:
        per mode key: the warm-up pass's outputs plus ``seconds`` (median over the repeats).
    """
    results = {m.key: render_pass(run, m, rays) for m in modes}
    times = {m.key: [] for m in modes}
    for _ in range(repeats):
        for m in modes:
            t0 = time.perf_counter()
            render_pass(run, m, rays)
            times[m.key].append(time.perf_counter() - t0)
    for m in modes:
        results[m.key]["seconds"] = statistics.median(times[m.key])
    return results


def flops_per_pixel(run, mode: Mode) -> float:
    """XLA's FLOP count of one jitted render chunk with ``mode``, divided by the chunk's rays."""
    n = run.cfg.eval_chunk
    o, d = np.asarray(run.rays["origins"][:n]), np.asarray(run.rays["directions"][:n])
    settings = mode.settings
    fn = lambda f, g, o, d: render_rays(f, g, o, d, jax.random.PRNGKey(0), settings, randomize=False)["rgb"]
    return cost_of(fn, run.state.params, mode.grid, o, d)["flops"] / n


def slots_per_ray(budget_per_ray: float, settings, rays_per_view: int, chunk: int) -> float:
    """Sample slots per ray the field is evaluated on: the static budget of each chunk over its real rays."""
    return settings.budget(budget_per_ray, chunk) * math.ceil(rays_per_view / chunk) / rays_per_view


def summarise(run, mode: Mode, result: dict, views, peak: float) -> dict:
    """The reported figures of one mode's timed passes over ``views``."""
    scene, chunk = run.scene, run.cfg.eval_chunk
    per_view = scene.height * scene.width
    n_rays = len(views) * per_view
    seconds = result["seconds"]
    fpp = flops_per_pixel(run, mode)
    gflops = fpp * n_rays / seconds / 1e9
    return {"mode": mode.key, "label": mode.label, "views": len(views), "seconds": seconds,
            "rays_per_s": n_rays / seconds,
            "density_samples_per_s": result["density_evals"] / seconds,
            "color_samples_per_s": result["color_evals"] / seconds,
            "density_per_ray": result["density_evals"] / n_rays, "color_per_ray": result["color_evals"] / n_rays,
            "density_slots_per_ray": slots_per_ray(mode.settings.density_budget, mode.settings, per_view, chunk),
            "color_slots_per_ray": slots_per_ray(mode.settings.color_budget, mode.settings, per_view, chunk),
            "flops_per_pixel": fpp, "gflops": gflops, "peak_percent": 100 * gflops / peak,
            "psnr": float(np.mean([float(psnr(img.reshape(scene.images[v].shape), scene.images[v]))
                                   for img, v in zip(result["images"], views)]))}


def render_modes(run) -> list[Mode]:
    """The three ways (a), (b), (c) of rendering the run's field."""
    full = dataclasses.replace(run.settings, density_budget=math.inf, color_budget=math.inf)
    return [Mode("a", "grid + compaction", run.grid, run.view_settings()),  # the budgets views render with
            Mode("b", "no grid, full budgets", None, full),
            Mode("c", "grid, full budgets", run.grid, full)]


def max_difference(results: dict, key: str, reference: str) -> float:
    """Largest absolute rgb difference between two modes' renders of the same views."""
    return float(max(np.max(np.abs(x - y)) for x, y in zip(results[key]["images"], results[reference]["images"])))


def markdown_table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def report(command: str, facts: dict, peak: float, run, curve, full: dict, compare: list[dict], repeats: int) -> str:
    """The Markdown report: machine, PSNR-vs-seconds, all-view render cost, three-way comparison."""
    s = run.settings
    base = next(r for r in compare if r["mode"] == "b")
    machine = (f"{facts['cpus']} CPUs ({facts['cpu_model']}), JAX {facts['jax']} on the {facts['backend']} backend, "
               f"Python {facts['python']}; 1-minute load average at start {facts['load_average_1min']}. "
               f"Matmul peak (median, jitted float32 2048x2048 @ 2048x2048, 2n^3 FLOPs): {peak:.1f} GFLOP/s.")
    curve_table = markdown_table(
        ["step", "training seconds", f"test PSNR ({CURVE_VIEWS} views, dB)", "batch PSNR (dB)"],
        [[c["step"], f"{c['seconds']:.1f}", f"{c['test_psnr']:.2f}", f"{c['train_psnr']:.2f}"] for c in curve])
    full_table = markdown_table(
        ["metric", "value"],
        [["test views (full images)", f"{full['views']} x {run.scene.width}x{run.scene.height}"],
         ["seconds per pass (median)", f"{full['seconds']:.3f}"],
         ["rays/s", f"{full['rays_per_s']:,.0f}"],
         ["density samples/s", f"{full['density_samples_per_s']:,.0f}"],
         ["colour samples/s", f"{full['color_samples_per_s']:,.0f}"],
         ["density samples/ray after compaction", f"{full['density_per_ray']:.2f}"],
         ["colour samples/ray after compaction", f"{full['color_per_ray']:.2f}"],
         ["density / colour slots per ray (static budgets)",
          f"{full['density_slots_per_ray']:.2f} / {full['color_slots_per_ray']:.2f}"],
         ["samples per ray before skipping (n_samples)", s.n_samples],
         ["FLOPs/pixel (XLA)", f"{full['flops_per_pixel']:,.0f}"],
         ["achieved GFLOP/s", f"{full['gflops']:.2f}"],
         ["% of matmul peak", f"{full['peak_percent']:.2f}"],
         ["test PSNR (dB)", f"{full['psnr']:.2f}"]])
    compare_table = markdown_table(
        ["mode", "rays/s", "density samples/ray (slots)", "colour samples/ray (slots)", "FLOPs/pixel",
         "% of peak", "PSNR (dB)", "max abs rgb diff vs (b)", "speed-up vs (b)"],
        [[f"({r['mode']}) {r['label']}", f"{r['rays_per_s']:,.0f}",
          f"{r['density_per_ray']:.2f} ({r['density_slots_per_ray']:.2f})",
          f"{r['color_per_ray']:.2f} ({r['color_slots_per_ray']:.2f})", f"{r['flops_per_pixel']:,.0f}",
          f"{r['peak_percent']:.2f}", f"{r['psnr']:.3f}", f"{r['max_diff_vs_b']:.1e}",
          f"{r['rays_per_s'] / base['rays_per_s']:.2f}x"] for r in compare])
    return "\n\n".join([
        "# TensoRF rendering benchmark (built-in `object` scene)",
        f"Command: `{command}`",
        f"Machine: {machine}",
        f"Run: TensoRF, preset \"fast\", {run.step} steps, {run.scene.width}x{run.scene.height} images "
        f"(as `make demo`); final grid {'x'.join(str(int(r)) for r in run.state.params.resolution)}, "
        f"occupancy grid {'x'.join(str(int(r)) for r in run.grid.mask.shape)} "
        f"({100 * float(run.grid.fraction):.1f} % occupied), training budgets {s.density_budget:.2f} "
        f"density / {s.color_budget:.2f} colour samples per ray.",
        "## Test PSNR against training seconds",
        "Seconds are the training steps' wall time, XLA compilation included (the step compiles twice: "
        "before the first alpha mask, and after it, which shrinks the box); evaluation is not counted.",
        curve_table,
        "## Rendering every test view with the run's settings (grid + compaction)",
        f"Median of {repeats} passes over all test views after a warm-up pass. Samples per ray count "
        "the samples evaluated after skipping and compaction; slots are the static budget the field is "
        "evaluated on (padding included), which is what the FLOPs count.",
        full_table,
        "## The same field rendered three ways",
        f"First {compare[0]['views']} test views, median of {repeats} interleaved passes per mode. "
        "(b) evaluates every sample slot of every ray (in-box samples counted, all slots computed); "
        "(c) masks the skipped samples but, with full budgets, still computes every slot. "
        "(a) and (c) composite the same samples, so their difference isolates compaction; "
        "(c) against (b) isolates the occupancy grid's skipping of near-empty space.",
        compare_table,
    ]) + "\n"


def write_csv(path: Path, facts: dict, peak: float, curve, full: dict, compare: list[dict]) -> None:
    """Long-format CSV: section, item, metric, value."""
    rows = [("machine", "", k, v) for k, v in facts.items()]
    rows.append(("machine", "", "matmul_peak_gflops", peak))
    rows += [("psnr_curve", c["step"], k, c[k]) for c in curve for k in ("seconds", "test_psnr", "train_psnr")]
    for section, results in (("render_all_test_views", [full]), ("render_three_ways", compare)):
        rows += [(section, r["mode"], k, v) for r in results for k, v in r.items() if k not in ("mode", "label")]
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["section", "item", "metric", "value"])
        writer.writerows(rows)


def plot_curve(path: Path, curve) -> None:
    """Test PSNR against training seconds, each point labelled with its step."""
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    x, y = [c["seconds"] for c in curve], [c["test_psnr"] for c in curve]
    ax.plot(x, y, "o-")
    for c in curve:
        ax.annotate(str(c["step"]), (c["seconds"], c["test_psnr"]), textcoords="offset points", xytext=(4, -10),
                    fontsize=8)
    ax.set_xlabel("training seconds (CPU, compilation included)")
    ax.set_ylabel(f"test PSNR on {CURVE_VIEWS} views (dB)")
    ax.set_title(f"TensoRF, built-in object scene, {SIZE}x{SIZE}, preset fast")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    args = parse_args(argv)
    steps, eval_every, repeats, n_compare, matmul_repeats = PLANS["quick" if args.quick else "full"]
    command = " ".join([os.path.relpath(sys.executable), *sys.argv])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    facts = machine_facts()
    peak = matmul_peak(matmul_repeats)

    scene = resolve_data("object", width=SIZE, height=SIZE)
    run, curve = train_with_curve(scene, steps, eval_every)

    modes = render_modes(run)
    views = list(scene.test_ids)
    rays = [view_rays(scene, int(v)) for v in views]
    full = summarise(run, modes[0], timed_passes(run, modes[:1], rays, repeats)["a"], views, peak)

    compare_views = views[:n_compare]
    results = timed_passes(run, modes, rays[:n_compare], repeats)
    compare = []
    for m in modes:
        row = summarise(run, m, results[m.key], compare_views, peak)
        row["max_diff_vs_b"] = max_difference(results, m.key, "b")
        compare.append(row)

    text = report(command, facts, peak, run, curve, full, compare, repeats)
    (out / "bench_render.md").write_text(text)
    write_csv(out / "bench_render.csv", facts, peak, curve, full, compare)
    plot_curve(out / "bench_render.png", curve)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
