"""The training loop shared by every method: progress, curve, evaluation, checkpoints, resume.

A *run* object (e.g. :class:`frugal_jax.methods.tensorf.TensoRFRun`) provides:
``step`` (int), ``objective`` (dict of terms), ``step_objective()`` (the objective the next step
evaluates, with its scheduled weights), ``rays`` (the training ray table a batch samples, see
:mod:`frugal_jax.train.custom`), ``mesh``, ``train_step() -> logs``,
``render_view(view) -> images``, ``checkpoint_tree()``, ``checkpoint_meta()``,
``like_tree(meta)`` and ``restore(tree, meta)``. The loop owns time keeping,
files and signals, so every method gets the same run directory.
"""

from __future__ import annotations

import contextlib
import signal
import time
import warnings
from pathlib import Path

from tqdm.auto import tqdm

from ..io import CHECKPOINT_NAME, inspect_latest, load_latest, previous_path, save_checkpoint
from ..io.rundir import RunDir, RunDirError, curve_columns
from .compiles import CompileLog
from .evaluate import evaluate_views
from .state import STEP_NAME

STAT_COLUMNS = ("psnr", "density_evals", "color_evals", "density_overflow", "color_overflow")


class _StopFlag:
    """Turns SIGINT/SIGTERM into a flag checked between steps (so a checkpoint is written first)."""

    def __init__(self):
        self.signum = None
        self._old = {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[s] = signal.signal(s, self._handle)
            except ValueError:  # not in the main thread
                pass
        return self

    def _handle(self, signum, frame):
        self.signum = signum

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)


class Interrupted(RuntimeError):
    """Training stopped by a signal after writing a checkpoint."""


def curve_terms(run, logs: dict) -> list[str]:
    """Curve columns between ``seconds`` and ``test_psnr``: total, each loss term, render statistics, the
    method's own logs (``run.curve_extras``, e.g. FrugalNeRF's coarse-scale PSNRs), then every log a
    term returned (``"<term>_<key>"``, e.g. FrugalNeRF's pseudo-depth acceptance rate ``geo_accept``)
    in the first step's ``logs``."""
    columns = ["loss", *run.objective.keys(), *STAT_COLUMNS, *getattr(run, "curve_extras", ())]
    return columns + [k for k in logs if _is_term_log(run, k) and k not in columns]


def _is_term_log(run, column: str) -> bool:
    """Whether ``column`` is named like a log of one of ``run``'s terms (``"<term>_<key>"``)."""
    return column.startswith(tuple(f"{name}_" for name in run.objective))


def resumed_curve_terms(run, path) -> list[str] | None:
    """The curve columns of a run being resumed, read from its ``curve.csv`` and checked against the
    run's own (:func:`curve_terms` without the first step's term logs, then only term logs), so that a
    curve of another run is refused before any step; None when there is no curve yet."""
    columns = curve_columns(path)
    if columns is None:
        return None
    fixed = curve_terms(run, {})
    if columns[:len(fixed)] != fixed or not all(_is_term_log(run, c) for c in columns[len(fixed):]):
        raise RunDirError(f"{path}: header {['step', 'seconds', *columns, 'test_psnr']} differs from the expected "
                          f"{['step', 'seconds', *fixed, 'test_psnr']} (then the terms' own logs)")
    return columns


#: what the training has cost so far, carried in each checkpoint so that a resumed run adds to it
TOTALS = ("train_seconds", "compile_seconds", "train_programs", "compiled_programs")


def try_resume(run, rundir: RunDir) -> dict:
    """Restore the newest good checkpoint of the run directory, if any; returns the :data:`TOTALS` so far
    (zero for a fresh run, and for a total a checkpoint written before it was recorded)."""
    folder = rundir.path / "checkpoints"
    ckpt = folder / CHECKPOINT_NAME
    if not (ckpt.exists() or previous_path(ckpt).exists()):
        return dict.fromkeys(TOTALS, 0)
    header = inspect_latest(folder)  # the newest good one: a missing or damaged newest falls back to .prev
    tree, step, meta = load_latest(folder, run.like_tree(header["meta"]))
    run.restore(tree, meta)
    return {k: meta.get(k) or 0 for k in TOTALS}


def save(run, rundir: RunDir, totals: dict) -> Path:
    """Write the run's checkpoint atomically with the training's :data:`TOTALS` (the previous one is
    kept as the fallback)."""
    meta = dict(run.checkpoint_meta(), **totals)
    return save_checkpoint(rundir.file("checkpoints", CHECKPOINT_NAME), run.checkpoint_tree(), run.step, meta)


#: steps after which a run that has never shaded a sample is reported as stuck
UNSHADED_STEPS = 50


def unshaded_warning(step: int, colour_evals: float) -> str | None:
    """The warning for a run that has evaluated no colour in its first :data:`UNSHADED_STEPS` steps
    (``colour_evals``: their total), else None. Colour is shaded only where a sample's compositing
    weight exceeds ``weight_threshold`` (TensoRF's rule): a field that starts nearly empty gets no
    weight above it, and where the background is black nothing else gives its density a gradient."""
    if step != UNSHADED_STEPS or colour_evals > 0:
        return None
    return (f"no sample was shaded in the first {step} steps: every compositing weight stayed under "
            "weight_threshold, so the field cannot leave its empty start (black background?); "
            "try --set weight_threshold=0")


def fit(run, rundir: RunDir, steps: int, *, log_every: int = 50, eval_every: int = 0, eval_views=None,
        ckpt_every: int = 1000, progress: bool = True, stop_after: int | None = None) -> dict:
    """Train ``run`` to ``steps`` steps, logging into ``rundir``.

    Args:
        run: the method's run object. rundir: the RunDir (resumed if it holds a checkpoint).
        steps: total steps. log_every: curve row interval. eval_every: test-PSNR interval (0: only at the end).
        eval_views: views for the periodic test PSNR (default: up to 3 test views).
        ckpt_every: checkpoint interval (also written at the end and on SIGINT/SIGTERM).
        progress: show a tqdm bar with loss and PSNR. stop_after: stop (with a checkpoint) after
            this step, as an interruption would (for tests).

    Returns:
        dict with train_seconds (all of the steps' wall time, compiling included), compile_seconds
        (the part of it spent tracing and compiling), train_programs (programs compiled for the
        training step: one per set of shapes and static settings) and compiled_programs (every
        program compiled during the steps, the events' helpers included), each summed over the
        processes of a resumed run (a resumed process compiles its step again), and the counts of
        samples dropped by the budgets.
    """
    before = try_resume(run, rundir) if rundir.resumed else dict.fromkeys(TOTALS, 0)
    train_seconds = float(before["train_seconds"])
    start = run.step
    views = list(run.scene.test_ids[:3]) if eval_views is None else list(eval_views)
    dropped = {"density_overflow": 0.0, "color_overflow": 0.0}
    colour_evals = 0.0
    bar = tqdm(total=steps, initial=start, disable=not progress, desc=run.name, dynamic_ncols=True)
    compiles = CompileLog()

    def totals() -> dict:
        return {"train_seconds": train_seconds, "compile_seconds": before["compile_seconds"] + compiles.seconds,
                "train_programs": before["train_programs"] + compiles.programs(STEP_NAME),
                "compiled_programs": before["compiled_programs"] + compiles.programs()}
    with contextlib.ExitStack() as files, _StopFlag() as flag:
        # a fresh curve is opened after the first step, whose logs name the terms' columns; a resumed
        # one is checked and reopened before any step
        columns = resumed_curve_terms(run, rundir.path / "curve.csv") if rundir.resumed else None
        curve = None if columns is None else files.enter_context(rundir.curve(columns, resume_step=start))
        while run.step < steps:
            t0 = time.perf_counter()
            with compiles:
                logs = run.train_step()
            train_seconds += time.perf_counter() - t0
            step = run.step
            if curve is None:
                curve = files.enter_context(rundir.curve(curve_terms(run, logs),
                                                         resume_step=start if rundir.resumed else None))
            for k in dropped:
                dropped[k] += logs[k]
            if "color_evals" in logs and start == 0:  # a run that shaded before a resume is not stuck
                colour_evals += float(logs["color_evals"])
                message = unshaded_warning(step, colour_evals)
                if message is not None:
                    warnings.warn(message, RuntimeWarning, stacklevel=2)
            test_psnr = None
            if eval_every and step % eval_every == 0 and step < steps:
                test_psnr = evaluate_views(run, views)["psnr"]
            if step % log_every == 0 or step == steps or test_psnr is not None:
                row = {k: logs[k] for k in curve.header if k in logs}
                curve.write(step, seconds=round(train_seconds, 4), test_psnr=test_psnr, **row)
                bar.set_postfix(loss=f"{logs['loss']:.4f}", psnr=f"{logs['psnr']:.2f}")
            bar.update(1)
            interrupted = flag.signum is not None or (stop_after is not None and step >= stop_after)
            if step % ckpt_every == 0 or step == steps or interrupted:
                save(run, rundir, totals())
            if interrupted:
                bar.close()
                raise Interrupted(f"stopped at step {step}; checkpoint in {rundir.path / 'checkpoints'}; "
                                  "continue with --resume")
    bar.close()
    return {**totals(), **{f"train_{k}": v for k, v in dropped.items()}}
