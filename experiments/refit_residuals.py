"""Can a refit's residuals still tell the moving rays the refit split keeps from the still rays it drops?

The residual round (:func:`frugal_jax.methods.static_refit.residual_round`) refits the static planes on the
rays the split keeps, then drops the kept rays next to a dropped one whose colour that refit misses by more
than 1e-3 (MSE) and keeps again the dropped rays it reproduces within 1e-4. What is left of the gap to the
refit on the exact masks lies on both sides: the moving rays still kept and the still rays still dropped.
For each given run of ``bench_static_split.py``'s 2000-step HP configuration (by default the two trainings
of ``refit_outline.py``), this script refits once on the split's rays before the round and, against the
exact masks, reports:

* the refit's colour MSE (and the full field's) on four kinds of training rays, as percentiles: kept rays
  next to a dropped one that show moving content or only still content, and dropped rays of either kind;
* how much of the moving content the moving rays kept show: the RMS difference between their colour and
  the exact static image's;
* the trade of a sharper drop half, the first refit's outline test (:func:`~.static_refit.outline_mismatch`)
  at a lower threshold and repeated on the rays it leaves (each pass reaches one pixel further into the
  kept rays), followed by the round's admit half: moving rays kept and still rays dropped per setting.
  One pass at 1e-3 is the round itself.

The settings of :data:`SCORED` (the round itself among them, as the reference of the same refit seed: the
run's, as ``PlaneRun.refit`` seeds it) are refitted on their rays and scored on the 20 test views as
``refit_capacity.py`` does. Writes ``<out>/refit_residuals.md`` (about 25 minutes per run on 2 cores: four
refits).

    python experiments/refit_residuals.py
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench_static_split import free_rays, opened_run, refit_scorer
from refit_capacity import BOX, HIGH_CONTRAST, score_cells
from refit_outline import RUNS

from frugal_jax.methods.static_refit import RESIDUAL_ADMIT, colour_mse, outline_mismatch, residual_round
from frugal_jax.methods.view_agreement import ImageRays

PERCENTILES = (25, 50, 75, 90)
#: Drop thresholds (colour MSE of the first refit) and passes of the sharper drop half.
DROP_MSES, PASSES = (1e-3, 5e-4, 3e-4), (1, 2, 3)
#: The (drop MSE, passes) settings refitted and scored: the round itself, the mildest sharper drop, and the
#: fewest passes at which the sharpest one stops dropping moving rays on the two default runs.
SCORED = ((1e-3, 1), (5e-4, 1), (3e-4, 2))


def residual_kinds(keep, free, layout: ImageRays) -> dict:
    """{label: (M,) bool}: the four kinds of training rays the residual table compares (module docs)."""
    edge = keep & layout.next_to(~keep)
    return {"kept next to a dropped ray, moving": edge & ~free, "kept next to a dropped ray, still": edge & free,
            "dropped, moving": ~keep & ~free, "dropped, still": ~keep & free}


def percentile_cells(values) -> str:
    """The :data:`PERCENTILES` of ``values`` as table cells (``-`` where there are none)."""
    if not len(values):
        return " | ".join("-" for _ in PERCENTILES)
    return " | ".join(f"{v:.1e}" for v in np.percentile(values, PERCENTILES))


def sharper_drop(keep, refitted, run, layout: ImageRays, drop_mse: float, passes: int) -> np.ndarray:
    """``keep`` less, ``passes`` times over, the kept rays next to a dropped one whose colour ``refitted`` misses
    by more than ``drop_mse`` (:func:`~frugal_jax.methods.static_refit.outline_mismatch`)."""
    for _ in range(passes):
        keep = keep & ~outline_mismatch(refitted, run.grid, run.rays, run.settings, run.cfg.eval_chunk, keep, layout,
                                        drop_mse)
    return keep


def run_lines(path: Path) -> tuple[list[str], list[str]]:
    """The residual rows and the trade rows of the run at ``path``."""
    trained, exact = opened_run(path, "train it first (see refit_outline.py's docs)")
    seed, cfg = trained.cfg.seed, trained.cfg
    free = free_rays(trained, exact)
    layout = ImageRays.of(trained.scene, trained.scene.train_ids)
    t0 = time.perf_counter()
    keep = trained.kept_rays(refit_residual_rounds=0)
    first = trained.refit(keep=keep, progress=True)
    print(f"seed {seed}: rays chosen and refitted in {time.perf_counter() - t0:.0f} s", flush=True)
    every = np.arange(layout.n_rays)
    full = trained.moving_content()[0]
    mse = {"refit": colour_mse(first, trained.grid, trained.rays, trained.settings, cfg.eval_chunk, every),
           "full field": colour_mse(full, trained.grid, trained.rays, trained.settings, cfg.eval_chunk, every)}
    residual_rows = [f"| {seed} | {kind} | {int(rays.sum())} | {percentile_cells(mse['refit'][rays])} | "
                     f"{percentile_cells(mse['full field'][rays])} |"
                     for kind, rays in residual_kinds(keep, free, layout).items()]
    admitted = residual_round(keep, first, trained.grid, trained.rays, trained.settings, cfg.eval_chunk, layout,
                              drop_mse=None, admit_mse=RESIDUAL_ADMIT) & ~keep
    train = np.asarray(trained.scene.train_ids)
    clean = exact.meta["static_images"][train].reshape(-1, 3)
    shown = np.sqrt(np.mean((np.asarray(trained.rays["rgb"]) - clean) ** 2, axis=-1))
    score = refit_scorer(trained, exact, BOX, HIGH_CONTRAST)
    trade_rows = []
    for drop_mse in DROP_MSES:
        for passes in PASSES:
            revised = sharper_drop(keep, first, trained, layout, drop_mse, passes) | admitted
            moving = revised & ~free
            scores = "- | - | - | -"
            if (drop_mse, passes) in SCORED:
                scores = score_cells(score(trained.refit(keep=revised, progress=True)))
            trade_rows.append(f"| {seed} | {drop_mse:g} | {passes} | {int(moving.sum())} | "
                              f"{int((free & ~revised).sum())} | {percentile_cells(shown[moving])} | {scores} |")
            print(trade_rows[-1], flush=True)
    print("\n".join(residual_rows + trade_rows), flush=True)
    return residual_rows, trade_rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", default=RUNS, help="finished 2000-step HP runs of the built-in dynamic scene")
    p.add_argument("--out", default="experiments/results/static_split")
    args = p.parse_args(argv)
    cuts = " | ".join(f"p{q}" for q in PERCENTILES)
    residuals = ["Colour MSE of a refit on the split's rays before the residual round, and of the full field, "
                 "on the training rays by kind (against the exact masks), as percentiles.", "",
                 f"| seed | rays | count | refit: {cuts.replace(' | p', ' | refit: p')} | "
                 f"full field: {cuts.replace(' | p', ' | full field: p')} |", "|" + "---|" * (3 + 2 * len(PERCENTILES))]
    trades = ["", "The round's drop half sharper (threshold, passes), then its admit half at "
              f"{RESIDUAL_ADMIT:g}: moving rays kept, still rays dropped, and how much moving content the moving "
              "rays kept show (RMS difference from the exact static colour, percentiles); the settings refitted: "
              "scores on the test views (absent %: colour / depth).", "",
              "| seed | drop MSE | passes | moving kept | still dropped | "
              f"shown: {cuts.replace(' | p', ' | shown: p')} | still PSNR vs exact | absent % | {BOX}: absent % | "
              f"absent % (colour), contrast {HIGH_CONTRAST:g} and more (pixels) |",
              "|" + "---|" * (9 + len(PERCENTILES))]
    for run in args.runs:
        residual_rows, trade_rows = run_lines(Path(run))
        residuals += residual_rows
        trades += trade_rows
    out = Path(args.out) / "refit_residuals.md"
    out.write_text("\n".join(residuals + trades) + "\n")
    print(out.read_text())


if __name__ == "__main__":
    main()
