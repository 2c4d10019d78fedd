"""Hyper-parameter sweeps from one spec file: expand a grid, train every run, tabulate and plot.

    python experiments/sweep.py experiments/sweeps/fewshot.json --workers 2
    python experiments/sweep.py SPEC --dry-run          # print the expanded commands, run nothing
    python experiments/sweep.py SPEC --out results/x    # default: experiments/results/sweeps/<name>

The spec is JSON (or TOML for a ``.toml`` file)::

    {"name": "fewshot",
     "methods": {"tensorf": {"base": {"batch_rays": 1024}},
                 "frugalnerf": {"base": {...}, "grid": {"geo_weight": [0.01, 0.1]}},
                 "frugalnerf-mono": {"method": "frugalnerf", "base": {"mono_weight": 0.05}}},
     "scenes": ["forward", "path/to/scene-folder"],
     "seeds": [0, 1],
     "train": {"steps": 300, "width": 64, "height": 48, "views": 2, "preset": "fast"}}

* ``methods``: label -> entry. The label is the method's name unless the entry names its
  ``method``; ``base`` holds config overrides for every run of the entry, ``grid`` maps config
  keys to lists of values whose cartesian product is swept (merged over ``base``). Keys are
  checked against the method's config dataclass (and values against their types) before
  anything runs.
* ``scenes``: built-in scene names or scene folders (relative paths are relative to the spec).
* ``seeds``: one run per seed (default ``[0]``), passed as ``--seed``. A built-in scene is
  rendered once, with scene seed 0, into the cache and every run trains on that folder, so
  seeds vary the initialisation and ray sampling, not the scene.
* ``train``: ``frugal-jax train`` flags shared by every run: steps, width, height, views,
  preset, protocol, eval_every, ckpt_every.
* ``slurm`` / ``ray`` (optional): options for those backends (see below).

Every run is named ``<label>-<scene>-<tag>-s<seed>`` (tag: the grid point as key=value pairs
joined by "+", or "base" without a grid) and trained by
``python -m frugal_jax.cli train METHOD --data SCENE ... --set k=v ... --out <out>/runs/<name>``
in its own process; its output goes to ``<out>/logs/<name>.log``. A run whose ``metrics.json``
exists is skipped, so re-running a sweep resumes it; a failed run is reported, the others go
on, and the exit status is 1 at the end. Then ``<out>/sweep.md`` and ``<out>/sweep.csv`` list
every finished run (and mean ± std over seeds per label, scene and tag in ``sweep.md`` and
``sweep_groups.csv``), and ``<out>/pareto.png`` plots PSNR against seconds and model MB.

Backends (``--backend``) send the same command lines elsewhere; the file system must be shared:

* ``local`` (default): ``--workers N`` processes at a time on this machine.
* ``submitit``: one SLURM job per pending run through submitit's ``AutoExecutor`` (folder
  ``<out>/submitit``); the spec's ``slurm`` table is passed to ``update_parameters``, e.g.
  ``"slurm": {"slurm_partition": "gpu", "gpus_per_node": 1, "timeout_min": 60}``. The sweep
  waits for the jobs, then collects. Needs ``pip install submitit``.
* ``ray``: one Ray task per pending run on the cluster ``ray.init`` finds (``$RAY_ADDRESS``,
  else a local one); the spec's ``ray`` table gives the task's resources, e.g.
  ``"ray": {"num_gpus": 1, "num_cpus": 4}``. Needs ``pip install ray``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import itertools
import json
import re
import statistics
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

#: ``train`` keys of a spec -> the type each must have (they become ``frugal-jax train`` flags)
TRAIN_KEYS = {"steps": int, "width": int, "height": int, "views": int, "preset": str, "protocol": str,
              "eval_every": int, "ckpt_every": int}
TOP_KEYS = ("name", "methods", "scenes", "seeds", "train", "slurm", "ray")
METHOD_KEYS = ("method", "base", "grid")
MAX_TAG = 60  # longer tags are cut and end in a hash of the whole tag


class SpecError(ValueError):
    """A sweep spec that cannot be run; the message names the spec file and the bad key."""


@dataclasses.dataclass(frozen=True)
class Entry:
    """One ``methods`` entry: its label, the method it trains, its base overrides and grid."""
    label: str
    method: str
    base: dict
    grid: dict


@dataclasses.dataclass(frozen=True)
class Spec:
    """A validated sweep spec."""
    path: str
    name: str
    entries: tuple[Entry, ...]
    scenes: tuple[str, ...]
    seeds: tuple[int, ...]
    train: dict
    slurm: dict
    ray: dict


@dataclasses.dataclass(frozen=True)
class Run:
    """One training run of a sweep."""
    name: str
    label: str
    method: str
    scene: str
    tag: str
    seed: int
    overrides: dict
    out: Path


# ----------------------------------------------------------------------------- the spec


def read_spec_file(path: str | Path) -> dict:
    """The raw content of a JSON or (``.toml``) TOML spec file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise SpecError(f"{path}: cannot read the spec ({err.strerror or err})") from None
    if path.suffix.lower() == ".toml":
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise SpecError(f"{path}: not valid TOML: {err}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise SpecError(f"{path}: not valid JSON: {err.msg} (line {err.lineno}, column {err.colno})") from None
    if not isinstance(data, dict):
        raise SpecError(f"{path}: the spec must be a JSON object, not {type(data).__name__}")
    return data


def load_spec(path: str | Path) -> Spec:
    """Read and validate a spec file."""
    return parse_spec(read_spec_file(path), path)


def _table(data: dict, key: str, where: str, default=None) -> dict:
    value = data.get(key, {} if default is None else default)
    if not isinstance(value, dict):
        raise SpecError(f"{where}: '{key}' must be a table (object), not {type(value).__name__}")
    return value


def _unknown(keys, allowed, where: str, what: str) -> None:
    extra = sorted(set(keys) - set(allowed))
    if extra:
        raise SpecError(f"{where}: unknown {what} {extra[0]!r}; allowed: {list(allowed)}")


def parse_spec(data: dict, path: str | Path = "<spec>") -> Spec:
    """Validate raw spec content (see the module docstring) into a :class:`Spec`."""
    where = str(path)
    _unknown(data, TOP_KEYS, where, "top-level key")
    name = data.get("name", Path(where).stem)
    if not isinstance(name, str) or not name or not re.fullmatch(r"[A-Za-z0-9._-]+", name):
        raise SpecError(f"{where}: 'name' must be a non-empty string of letters, digits, '.', '_', '-'")
    methods = _table(data, "methods", where)
    if not methods:
        raise SpecError(f"{where}: 'methods' is missing or empty")
    entries = tuple(parse_entry(label, entry, where) for label, entry in methods.items())
    scenes = parse_scenes(data.get("scenes"), path)
    seeds = data.get("seeds", [0])
    if (not isinstance(seeds, list) or not seeds
            or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)):
        raise SpecError(f"{where}: 'seeds' must be a non-empty list of integers, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise SpecError(f"{where}: 'seeds' repeats a seed: {seeds}")
    train = parse_train(_table(data, "train", where), where)
    return Spec(where, name, entries, scenes, tuple(seeds), train, _table(data, "slurm", where),
                _table(data, "ray", where))


def parse_entry(label: str, entry, where: str) -> Entry:
    """One ``methods`` entry, its keys and values checked against the method's config dataclass."""
    from frugal_jax.methods import METHODS

    at = f"{where}: methods.{label}"
    if not isinstance(entry, dict):
        raise SpecError(f"{at}: must be a table with 'base' and/or 'grid', not {type(entry).__name__}")
    _unknown(entry, METHOD_KEYS, at, "key")
    if not re.fullmatch(r"[A-Za-z0-9._-]+", label):
        raise SpecError(f"{at}: a label may hold only letters, digits, '.', '_', '-'")
    method = entry.get("method", label)
    if method not in METHODS:
        raise SpecError(f"{at}: unknown method {method!r}; available: {sorted(METHODS)}")
    config_cls = METHODS[method][0]
    base, grid = _table(entry, "base", at), _table(entry, "grid", at)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SpecError(f"{at}.grid.{key}: must be a non-empty list of values, got {values!r}")
    for key, value in base.items():
        check_setting(config_cls, key, [value], f"{at}.base")
    for key, values in grid.items():
        check_setting(config_cls, key, values, f"{at}.grid")
    return Entry(label, method, dict(base), dict(grid))


def check_setting(config_cls, key: str, values: list, at: str) -> None:
    """Refuse a config key the dataclass lacks, or a value of the wrong type."""
    from frugal_jax.settings import parse_overrides

    fields = {f.name for f in dataclasses.fields(config_cls)}
    if key == "seed":
        raise SpecError(f"{at}: unknown config key 'seed' here; list seeds in the top-level 'seeds'")
    if key not in fields:
        raise SpecError(f"{at}: unknown config key {key!r} for {config_cls.__name__}; settings: {sorted(fields)}")
    for v in values:
        try:
            parse_overrides(config_cls, [f"{key}={format_value(v)}"])
        except ValueError as err:
            raise SpecError(f"{at}.{key}: {err}") from None


def parse_scenes(scenes, path: str | Path) -> tuple[str, ...]:
    """Built-in scene names as they are, folders resolved against the spec's folder (which must exist)."""
    from frugal_jax.data import BUILTIN_SCENES

    where = str(path)
    if not isinstance(scenes, list) or not scenes or not all(isinstance(s, str) and s for s in scenes):
        raise SpecError(f"{where}: 'scenes' must be a non-empty list of built-in names {list(BUILTIN_SCENES)} "
                        f"or folders, got {scenes!r}")
    out = []
    for s in scenes:
        if s in BUILTIN_SCENES:
            out.append(s)
            continue
        folder = Path(s) if Path(s).is_absolute() else Path(path).parent / s
        if not folder.is_dir():
            raise SpecError(f"{where}: scenes: {s!r} is neither a built-in scene {list(BUILTIN_SCENES)} "
                            f"nor a folder ({folder} not found)")
        out.append(str(folder))
    return tuple(out)


def parse_train(train: dict, where: str) -> dict:
    """The shared ``train`` flags, each of its expected type."""
    _unknown(train, TRAIN_KEYS, f"{where}: train", "key")
    for key, value in train.items():
        kind = TRAIN_KEYS[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise SpecError(f"{where}: train.{key} must be {kind.__name__}, got {value!r}")
    if train.get("preset", "fast") not in ("paper", "fast"):
        raise SpecError(f"{where}: train.preset must be 'paper' or 'fast', got {train['preset']!r}")
    return dict(train)


# ----------------------------------------------------------------------------- expansion


def format_value(value) -> str:
    """A spec value as ``--set`` reads it: lists comma-joined, booleans lower-case."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return ",".join(format_value(v) for v in value)
    return str(value)


def grid_points(grid: dict) -> list[dict]:
    """The cartesian product of a grid's value lists, keys in sorted order ([{}] for no grid)."""
    keys = sorted(grid)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=,+-]", "-", text)


def tag_of(point: dict) -> str:
    """A short readable tag of a grid point: ``key=value`` pairs joined by "+", or "base"."""
    if not point:
        return "base"
    tag = _slug("+".join(f"{k}={format_value(v)}" for k, v in sorted(point.items())))
    if len(tag) > MAX_TAG:
        tag = tag[:MAX_TAG - 9] + "~" + hashlib.sha1(tag.encode()).hexdigest()[:8]
    return tag


def run_name(label: str, scene: str, tag: str, seed: int) -> str:
    """``<label>-<scene folder name>-<tag>-s<seed>``."""
    return f"{label}-{_slug(Path(scene).name)}-{tag}-s{seed}"


def expand(spec: Spec, out: str | Path) -> list[Run]:
    """Every run of a spec: entry x grid point x scene x seed, in that order; names must be unique."""
    runs = []
    for entry in spec.entries:
        for point in grid_points(entry.grid):
            tag = tag_of(point)
            for scene in spec.scenes:
                for seed in spec.seeds:
                    name = run_name(entry.label, scene, tag, seed)
                    runs.append(Run(name, entry.label, entry.method, scene, tag, seed, {**entry.base, **point},
                                    Path(out) / "runs" / name))
    seen = set()
    for r in runs:
        if r.name in seen:
            raise SpecError(f"{spec.path}: two runs are both named {r.name!r} (a repeated grid value or scene "
                            f"folder name?)")
        seen.add(r.name)
    return runs


def scene_data(scene: str, train: dict) -> str:
    """The ``--data`` of a scene: a folder as given; a built-in name rendered once with scene seed 0
    (at the sweep's image size) into the cache, so every seed trains on the same scene."""
    from frugal_jax.data.builtin import BUILTIN_SCENES, builtin_scene_dir
    if scene not in BUILTIN_SCENES:
        return scene
    return str(builtin_scene_dir(scene, width=int(train.get("width", 100)), height=int(train.get("height", 100)),
                                 seed=0))


def train_command(run: Run, train: dict, python: str = sys.executable) -> list[str]:
    """The ``frugal-jax train`` command line of a run."""
    cmd = [python, "-m", "frugal_jax.cli", "train", run.method, "--data", scene_data(run.scene, train), "--seed",
           str(run.seed)]
    for key, value in train.items():
        cmd += [f"--{key.replace('_', '-')}", str(value)]
    for key, value in run.overrides.items():
        cmd += ["--set", f"{key}={format_value(value)}"]
    return cmd + ["--out", str(run.out), "--overwrite", "--no-progress"]


def log_path(run: Run) -> Path:
    """``<out>/logs/<name>.log``: the run's stdout and stderr."""
    return run.out.parent.parent / "logs" / f"{run.name}.log"


def is_finished(run: Run) -> bool:
    return (run.out / "metrics.json").is_file()


# ----------------------------------------------------------------------------- running


def run_logged(cmd: list[str], log: Path) -> int:
    """Run a command with its stdout and stderr written to ``log``; returns its exit status."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as fh:
        return subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                              check=False).returncode


def log_tail(log: Path, lines: int = 15) -> str:
    """The last lines of a log (empty if there is none)."""
    try:
        return "\n".join(log.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def run_local(todo: list[tuple[Run, list[str]]], workers: int = 1) -> dict[str, str]:
    """Run (run, command) pairs, ``workers`` processes at a time. Returns {name: "ok" | "failed"}."""
    status = {}
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        started = {pool.submit(_timed, cmd, log_path(run)): run for run, cmd in todo}
        for future in as_completed(started):
            run = started[future]
            rc, seconds = future.result()
            status[run.name] = report(run, rc, seconds)
    return status


def _timed(cmd: list[str], log: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    return run_logged(cmd, log), time.perf_counter() - t0


def report(run: Run, rc: int, seconds: float | None = None) -> str:
    """Print one line for a finished process (and a failed one's log tail); returns its status."""
    ok = rc == 0 and is_finished(run)
    took = "" if seconds is None else f" in {seconds:.0f} s"
    if ok:
        print(f"[ok] {run.name}{took}", flush=True)
        return "ok"
    print(f"[FAILED] {run.name}: exit status {rc}{took}; log {log_path(run)}:\n{log_tail(log_path(run))}",
          file=sys.stderr, flush=True)
    return "failed"


def _runner():
    """A self-contained function (no module globals, so cloudpickle ships it by value) for remote backends."""
    def run_cmd(cmd, log):
        import pathlib
        import subprocess
        pathlib.Path(log).parent.mkdir(parents=True, exist_ok=True)
        with open(log, "w") as fh:
            return subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                  check=False).returncode
    return run_cmd


def require(package: str):
    """Import an optional backend package, or say how to install it."""
    import importlib
    import importlib.util
    if importlib.util.find_spec(package) is None:
        raise SpecError(f"--backend {package} needs the {package} package: pip install {package}")
    return importlib.import_module(package)


def run_submitit(todo: list[tuple[Run, list[str]]], spec: Spec, out: Path) -> dict[str, str]:
    """One SLURM job per command through submitit; waits for them all."""
    submitit = require("submitit")
    executor = submitit.AutoExecutor(folder=str(out / "submitit"))
    executor.update_parameters(name=f"sweep-{spec.name}", **spec.slurm)
    fn = _runner()
    with executor.batch():  # one job array
        jobs = [(run, executor.submit(fn, cmd, str(log_path(run)))) for run, cmd in todo]
    print(f"submitted {len(jobs)} jobs to SLURM (logs in {out / 'submitit'}); waiting", flush=True)
    status = {}
    for run, job in jobs:
        try:
            rc = job.result()
        except Exception as err:  # noqa: BLE001 - the job itself failed (preempted, out of time, ...)
            print(f"[FAILED] {run.name}: job {job.job_id}: {err}", file=sys.stderr, flush=True)
            status[run.name] = "failed"
            continue
        status[run.name] = report(run, rc)
    return status


def run_ray(todo: list[tuple[Run, list[str]]], spec: Spec) -> dict[str, str]:
    """One Ray task per command on the cluster ``ray.init()`` finds; waits for them all."""
    ray = require("ray")
    ray.init()
    task = ray.remote(**spec.ray)(_runner()) if spec.ray else ray.remote(_runner())
    refs = {task.remote(cmd, str(log_path(run))): run for run, cmd in todo}
    status = {}
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        run = refs[done[0]]
        try:
            status[run.name] = report(run, ray.get(done[0]))
        except Exception as err:  # noqa: BLE001 - the task itself failed
            print(f"[FAILED] {run.name}: ray task: {err}", file=sys.stderr, flush=True)
            status[run.name] = "failed"
    return status


def run_sweep(spec: Spec, runs: list[Run], *, backend: str = "local", workers: int = 1,
              out: Path | None = None) -> dict[str, str]:
    """Train every unfinished run on a backend. Returns {name: "skipped" | "ok" | "failed"} in run order."""
    status = {r.name: "skipped" for r in runs if is_finished(r)}
    for name in status:
        print(f"[skip] {name}: metrics.json exists", flush=True)
    todo = [(r, train_command(r, spec.train)) for r in runs if r.name not in status]
    if todo:
        print(f"running {len(todo)} of {len(runs)} runs on {backend}", flush=True)
        if backend == "local":
            status.update(run_local(todo, workers))
        elif backend == "submitit":
            status.update(run_submitit(todo, spec, out))
        elif backend == "ray":
            status.update(run_ray(todo, spec))
        else:
            raise SpecError(f"unknown backend {backend!r}; use local, submitit or ray")
    return {r.name: status[r.name] for r in runs}


# ----------------------------------------------------------------------------- collecting


def collect(runs: list[Run]) -> list[dict]:
    """One row per finished run: its sweep coordinates and the metrics ``runs.summarise`` reads."""
    from frugal_jax.runs import summarise

    done = [r for r in runs if is_finished(r)]
    rows = summarise([r.out for r in done])
    return [{"name": r.name, "label": r.label, "scene": Path(r.scene).name, "tag": r.tag, "seed": r.seed, **row,
             "run": str(r.out)} for r, row in zip(done, rows)]


GROUP_METRICS = ("psnr", "ssim", "train_seconds", "flops_per_pixel", "model_bytes")


def mean_std(values) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (0 for one value) of the values that are not None."""
    values = [float(v) for v in values if v is not None]
    if not values:
        return None, None
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0


def group_rows(rows: list[dict]) -> list[dict]:
    """Mean and std over seeds of each (label, scene, tag) group, in first-seen order."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["label"], r["scene"], r["tag"]), []).append(r)
    out = []
    for (label, scene, tag), members in groups.items():
        g = {"label": label, "scene": scene, "tag": tag, "seeds": len(members)}
        for key in GROUP_METRICS:
            g[f"{key}_mean"], g[f"{key}_std"] = mean_std(m[key] for m in members)
        out.append(g)
    return out


def _f(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _pm(g: dict, key: str, spec: str, scale: float = 1.0) -> str:
    mean, std = g[f"{key}_mean"], g[f"{key}_std"]
    return "-" if mean is None else f"{mean / scale:{spec}} ± {std / scale:{spec}}"


def sweep_markdown(name: str, rows: list[dict], groups: list[dict]) -> str:
    """Markdown: every finished run, then mean ± std over seeds per (label, scene, tag)."""
    lines = [f"# Sweep {name}", "", f"{len(rows)} finished runs.", "",
             "| method | scene | tag | seed | PSNR | SSIM | train s | MFLOPs/px | model MB |", "|" + "---|" * 9]
    for r in rows:
        lines.append(f"| {r['label']} | {r['scene']} | {r['tag']} | {r['seed']} | {_f(r['psnr'], '.2f')} | "
                     f"{_f(r['ssim'], '.3f')} | {_f(r['train_seconds'], '.1f')} | "
                     f"{_f(None if r['flops_per_pixel'] is None else r['flops_per_pixel'] / 1e6, '.2f')} | "
                     f"{_f(None if r['model_bytes'] is None else r['model_bytes'] / 2 ** 20, '.3f')} |")
    lines += ["", "Mean ± standard deviation over seeds:", "",
              "| method | scene | tag | seeds | PSNR | SSIM | train s | MFLOPs/px | model MB |", "|" + "---|" * 9]
    for g in groups:
        lines.append(f"| {g['label']} | {g['scene']} | {g['tag']} | {g['seeds']} | {_pm(g, 'psnr', '.2f')} | "
                     f"{_pm(g, 'ssim', '.3f')} | {_pm(g, 'train_seconds', '.1f')} | "
                     f"{_pm(g, 'flops_per_pixel', '.2f', 1e6)} | {_pm(g, 'model_bytes', '.3f', 2 ** 20)} |")
    return "\n".join(lines) + "\n"


def write_csv(rows: list[dict], path: Path) -> None:
    """Rows (dicts with the same keys) as CSV with a header."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def write_results(spec: Spec, runs: list[Run], out: Path) -> list[dict]:
    """sweep.md, sweep.csv, sweep_groups.csv and pareto.png of the finished runs; returns the rows."""
    from frugal_jax.runs import pareto_plot

    rows = collect(runs)
    if not rows:
        print("no finished runs to tabulate", flush=True)
        return rows
    groups = group_rows(rows)
    (out / "sweep.md").write_text(sweep_markdown(spec.name, rows, groups))
    write_csv(rows, out / "sweep.csv")
    write_csv(groups, out / "sweep_groups.csv")
    pareto_plot(rows, out / "pareto.png")
    return rows


# ----------------------------------------------------------------------------- command line


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", help="sweep spec (.json, or .toml)")
    p.add_argument("--out", default=None, help="sweep folder (default experiments/results/sweeps/<name>)")
    p.add_argument("--workers", type=int, default=1, help="local backend: runs at a time (default 1)")
    p.add_argument("--backend", choices=("local", "submitit", "ray"), default="local")
    p.add_argument("--dry-run", action="store_true", help="print the expanded commands and stop")
    return p


def main(argv=None) -> int:
    """Run a sweep; returns 0, 1 if a run failed, 2 for a bad spec."""
    args = _parser().parse_args(argv)
    try:
        if args.workers < 1:
            raise SpecError(f"--workers must be at least 1, got {args.workers}")
        spec = load_spec(args.spec)
        out = Path(args.out or Path("experiments/results/sweeps") / spec.name)
        runs = expand(spec, out)
        if args.dry_run:
            import shlex
            for r in runs:
                done = "  # finished" if is_finished(r) else ""
                print(shlex.join(train_command(r, spec.train)) + done)
            return 0
        if args.backend != "local":
            require(args.backend)  # before anything runs
        out.mkdir(parents=True, exist_ok=True)
        status = run_sweep(spec, runs, backend=args.backend, workers=args.workers, out=out)
    except SpecError as err:
        print(f"sweep: error: {err}", file=sys.stderr)
        return 2
    rows = write_results(spec, runs, out)
    if rows:
        print((out / "sweep.md").read_text(), end="")
        print(f"wrote {out / 'sweep.md'}, {out / 'sweep.csv'}, {out / 'pareto.png'}")
    counts = {s: sum(v == s for v in status.values()) for s in ("ok", "skipped", "failed")}
    print(f"sweep {spec.name}: {counts['ok']} trained, {counts['skipped']} skipped, {counts['failed']} failed")
    failed = [n for n, s in status.items() if s == "failed"]
    if failed:
        print("failed runs: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
