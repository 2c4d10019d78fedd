"""Memory benchmark: a long training run's resident memory stays flat.

    python experiments/bench_memory.py                      # about 20 minutes on 2 busy cores
    python experiments/bench_memory.py --steps 200 --out /tmp/mem   # a quick check

Each run is ``frugal-jax train`` in its own process, started afresh (``--overwrite``), on a
32 x 32 built-in scene: TensoRF (``--preset fast``) on the object scene and FrugalNeRF on the
forward-facing scene from 2 views. The runs write a checkpoint every 1/5 and evaluate test PSNR
every 1/10 of the steps, so the periodic paths (test renders, checkpoint writes, curve rows)
run many times. While a run trains this script samples, every 0.5 s, the process's resident set
size (``VmRSS`` of ``/proc/<pid>/status``) and the step it has reached (the last row of its
``curve.csv``, written every 50 steps).

Warm-up ends at 10 % of the steps or 50 steps after the last change of the model's shapes
(the fast preset's grid upsampling and alpha masks, read from the run's config.json),
whichever is later: up to then the grid grows and new shapes are compiled, so memory may rise.

Writes to ``<out>``:

* ``bench_memory.md`` / ``.csv``: per run the RSS when the run reached 10 %, 50 % and 100 % of
  its steps (100 %: the last sample before the final evaluation), the median over the second
  half of the steps, the slope of a least-squares line through the samples after warm-up (MB
  per 1000 steps), the ratio of the last training sample to the first after warm-up, the change
  from 60 % to 100 %, the peak (final evaluation included) and the wall time; medians over
  ``--repeats`` runs when repeated.
* ``samples.csv``: every sample (run, seconds, step, RSS in MB); ``runs.json``: each run's steps,
  warm-up and wall time (``--replot`` rebuilds the tables and plot from these two).
* ``rss.png``: RSS against step and against seconds.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchlib import write_csv

SIZE = 32
#: name: train arguments after ``frugal-jax train`` (steps, output, checkpoint and eval intervals added).
RUNS = {
    "tensorf-object": ["tensorf", "--data", "object", "--preset", "fast", "--set", "batch_rays=512"],
    "frugalnerf-forward-2v": ["frugalnerf", "--data", "forward", "--views", "2", "--preset", "fast",
                              "--set", "batch_rays=256", "--set", "ndc_samples=32"],
}
INTERVAL = 0.5  # seconds between samples


def rss_mb(pid: int) -> float | None:
    """Resident set size of process ``pid`` in MB (VmRSS), or None once it has exited."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def last_step(curve: Path) -> int:
    """The step of the last complete row of a curve.csv being written (0 before the first row)."""
    try:
        lines = curve.read_text().splitlines()
    except (FileNotFoundError, UnicodeDecodeError):
        return 0
    for line in reversed(lines[1:]):
        try:
            return int(float(line.split(",", 1)[0]))
        except ValueError:
            continue
    return 0


def sample_run(name: str, argv: list[str], work: Path, steps: int) -> dict:
    """Train one run in a subprocess, sampling its RSS and step; returns the samples and wall time."""
    run_dir, cache = work / "runs" / name, work / "cache"
    cmd = [sys.executable, "-m", "frugal_jax.cli", "train", *argv, "--width", str(SIZE), "--height", str(SIZE),
           "--steps", str(steps), "--ckpt-every", str(max(steps // 5, 1)), "--eval-every", str(max(steps // 10, 1)),
           "--out", str(run_dir), "--overwrite", "--no-progress"]
    print("==", " ".join(cmd[3:]), flush=True)
    env = dict(os.environ, FRUGAL_JAX_CACHE=str(cache))
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL)
    samples = []  # (seconds, step, rss MB)
    while proc.poll() is None:
        rss = rss_mb(proc.pid)
        if rss is not None:
            samples.append((time.perf_counter() - start, last_step(run_dir / "curve.csv"), rss))
        time.sleep(INTERVAL)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{name}: frugal-jax train exited with status {proc.returncode}")
    config = json.loads((run_dir / "config.json").read_text())["config"]
    return {"name": name, "samples": np.array(samples), "wall": wall, "steps": steps,
            "warmup_step": warmup_step(config, steps)}


def warmup_step(config: dict, steps: int) -> int:
    """The step after which the model's shapes stop changing (see the module docs)."""
    events = [int(s) for key in ("upsample_steps", "alpha_mask_steps") for s in (config.get(key) or ()) if s <= steps]
    return max(int(round(0.1 * steps)), max(events, default=0) + 50)


def summarise(res: dict) -> dict:
    """The table row of one run (MB, MB per 1000 steps)."""
    s, steps = res["samples"], res["steps"]
    t, step, rss = s[:, 0], s[:, 1], s[:, 2]
    training = np.nonzero((step > 0) & (step < steps))[0]
    end = training[-1]  # the last sample before the final step's row: training over, final evaluation not begun

    def at(fraction):
        hit = training[step[training] >= fraction * steps]
        return float(rss[hit[0]]) if hit.size else float("nan")

    warm = res["warmup_step"]
    after = training[(step[training] >= warm) & (training <= end)]
    slope = float(np.polyfit(step[after], rss[after], 1)[0] * 1000.0) if after.size >= 3 else float("nan")
    second_half = training[(step[training] >= 0.5 * steps) & (training <= end)]
    return {"run": res["name"], "steps": steps, "warmup_step": warm, "rss_10pct_mb": at(0.1), "rss_50pct_mb": at(0.5),
            "rss_100pct_mb": float(rss[end]), "median_2nd_half_mb": float(np.median(rss[second_half])),
            "slope_mb_per_1000_steps": slope, "last_over_first_after_warmup": float(rss[after[-1]] / rss[after[0]]),
            "change_last_40pct_mb": float(rss[end] - at(0.6)), "peak_mb": float(rss.max()), "wall_seconds": res["wall"], "samples": len(s),
            "train_seconds": float(t[end] - t[training[0]])}


def save_results(results: list[dict], out: Path) -> None:
    """``samples.csv`` (every sample) and ``runs.json`` (each run's steps, warm-up and wall time)."""
    with open(out / "samples.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "index", "seconds", "step", "rss_mb"])
        for i, res in enumerate(results):
            for t, step, rss in res["samples"]:
                w.writerow([res["name"], i, f"{t:.2f}", int(step), f"{rss:.1f}"])
    meta = [{k: res[k] for k in ("name", "steps", "warmup_step", "wall")} for res in results]
    (out / "runs.json").write_text(json.dumps(meta, indent=1) + "\n")


def load_results(out: Path) -> list[dict]:
    """The results :func:`save_results` wrote."""
    meta = json.loads((out / "runs.json").read_text())
    with open(out / "samples.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for i, res in enumerate(meta):
        res["samples"] = np.array([(float(r["seconds"]), int(r["step"]), float(r["rss_mb"]))
                                   for r in rows if int(r["index"]) == i])
    return meta


def markdown(rows: list[dict]) -> str:
    head = ("| run | steps | warm-up until step | RSS at 10 % (MB) | at 50 % | at 100 % | median, 2nd half | "
            "slope after warm-up (MB / 1000 steps) | last / first after warm-up | change 60 % -> 100 % (MB) | "
            "peak incl. final eval (MB) | "
            "wall (s) |")
    lines = [head, "|" + "---|" * head.count(" | ") + "---|"]
    for r in rows:
        lines.append(f"| {r['run']} | {r['steps']} | {r['warmup_step']} | {r['rss_10pct_mb']:.0f} | "
                     f"{r['rss_50pct_mb']:.0f} | {r['rss_100pct_mb']:.0f} | {r['median_2nd_half_mb']:.0f} | "
                     f"{r['slope_mb_per_1000_steps']:+.2f} | {r['last_over_first_after_warmup']:.3f} | "
                     f"{r['change_last_40pct_mb']:+.1f} | "
                     f"{r['peak_mb']:.0f} | {r['wall_seconds']:.0f} |")
    return "\n".join(lines) + "\n"


def median_rows(rows: list[dict]) -> list[dict]:
    """One row per run name: the median of each number over its repeats."""
    out = []
    for name in dict.fromkeys(r["run"] for r in rows):
        mine = [r for r in rows if r["run"] == name]
        out.append({k: (v if isinstance(v, str) else type(v)(np.median([m[k] for m in mine])))
                    for k, v in mine[0].items()})
    return out


def plot(results: list[dict], rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (by_step, by_time) = plt.subplots(1, 2, figsize=(11, 3.8))
    for res, row in zip(results, rows):
        s = res["samples"]
        training = s[:, 1] > 0
        line = by_step.plot(s[training, 1], s[training, 2], ".", markersize=3, label=res["name"])[0]
        by_step.axvline(row["warmup_step"], color=line.get_color(), linestyle=":", linewidth=1)
        by_time.plot(s[:, 0], s[:, 2], "-", color=line.get_color(), label=res["name"])
    by_step.set_xlabel("training step (dotted: end of warm-up)")
    by_time.set_xlabel("seconds since the process started (all phases)")
    for ax in (by_step, by_time):
        ax.set_ylabel("resident memory (MB)")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("frugal-jax train: resident memory of the training process (VmRSS, every 0.5 s)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--runs", default=",".join(RUNS), help=f"comma-separated, of {list(RUNS)}")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "memory"))
    p.add_argument("--replot", action="store_true", help="rebuild the tables and plot from <out>/samples.csv and "
                   "<out>/runs.json without training")
    p.add_argument("--work", default=None, help="where the runs and built-in scenes go (default: a temporary "
                   "folder, removed at the end)")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = [n.strip() for n in args.runs.split(",") if n.strip()]
    unknown = sorted(set(names) - set(RUNS))
    if unknown:
        raise SystemExit(f"unknown run {unknown[0]!r}; choose from {list(RUNS)}")
    if args.replot:
        results = load_results(out)
        names = list(dict.fromkeys(r["name"] for r in results))
        args.steps, args.repeats = results[0]["steps"], len(results) // len(names)
    else:
        work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench_memory."))
        try:
            results = [sample_run(n, RUNS[n], work, args.steps) for _ in range(args.repeats) for n in names]
        finally:
            if not args.work:
                shutil.rmtree(work, ignore_errors=True)
        save_results(results, out)
    rows = [summarise(r) for r in results]
    table = median_rows(rows)
    write_csv(table, out / "bench_memory.csv")
    note = (f"\n{SIZE}x{SIZE} built-in scenes, {args.steps} steps, {args.repeats} run(s) each (medians); RSS = VmRSS "
            "of the training process sampled every 0.5 s; the step of a sample is the last curve.csv row "
            "(every 50 steps). Command: `python experiments/bench_memory.py" +
            (f" --steps {args.steps}" if args.steps != 1000 else "") + "`.\n")
    (out / "bench_memory.md").write_text(markdown(table) + note)
    plot(results[: len(names)], rows[: len(names)], out / "rss.png")
    print(markdown(table) + note, end="")


if __name__ == "__main__":
    main()
