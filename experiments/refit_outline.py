"""Which training rays poison the refit split, and does the outline test remove them? Two trainings compared.

The refit split (:mod:`frugal_jax.methods.static_refit`) trains the static planes on the training rays
it judges free of moving content. Against the exact masks of the built-in scene, 100 to 300 of the
rays it keeps show moving content: pixels on the outline of a moving object, which mix it with what
lies behind (the exact images average 2 x 2 rays per pixel) while the full field's outline is off by a
pixel or so. The outline test (``refit_outline_mse``) drops the kept rays next to a dropped one whose
colour the full field does not reproduce.

For each given run of ``bench_static_split.py``'s 2000-step HP configuration (by default the bench's run
and a second training with another seed; train it with the command below), this script refits the
static planes on three choices of rays and scores the 20 test views as ``refit_capacity.py`` does:

* ``refit split``: the rays the split keeps with the outline test and the residual round off (the
  bench's ``refit`` row before the residual round was switched on);
* ``refit split, outline test``: the same with ``refit_outline_mse`` = :data:`OUTLINE_MSE`;
* ``refit split less moving rays``: the split's rays without those the exact masks show moving content
  in (no split can know them): what the moving rays it keeps cost;
* ``exact masks``: the training rays the exact scene shows free of moving content (the best any choice
  of rays can do).

``rays_of`` also gives ``refit split, disagreement test`` (``refit_disagree_mse`` = :data:`DISAGREE_MSE`)
and ``refit split, residual round`` (``refit_residual_rounds`` = 1: the split's rays revised by a refit on
them), which ``refit_seeds.py --choices`` refits.

Beside the scores it counts, against the exact masks, the kept rays that show moving content and the
rays of still content that are dropped. Writes ``<out>/refit_outline.md`` (about 30 minutes per run on
2 cores: four refits).

    python experiments/refit_outline.py
    python -m frugal_jax.cli train waveplanes --data dynamic --width 64 --height 64 --steps 2000 \\
        --preset fast --seed 1 --eval-every 500 --set batch_rays=1024 --set ndc_samples=64 --set fusion=hp \\
        --out experiments/results/static_split_seed1/runs/dynamic-hp-2000     # the second training (15 min)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bench_static_split import free_rays, opened_run, refit_scorer
from refit_capacity import BOX, HIGH_CONTRAST, score_cells

RUNS = ("experiments/results/static_split/runs/dynamic-hp-2000",
        "experiments/results/static_split_seed1/runs/dynamic-hp-2000")
OUTLINE_MSE = 3e-4
DISAGREE_MSE = 1e-3
CHOICES = ("refit split", "refit split, outline test", "refit split less moving rays", "exact masks")
#: Choices ``rays_of`` also knows, which this script does not refit by default (``refit_seeds.py --choices``).
MORE_CHOICES = ("refit split, disagreement test", "refit split, residual round")


def rays_of(trained, free, choice: str) -> tuple[np.ndarray, dict]:
    """The training rays of ``choice`` (:data:`CHOICES`; ``free``: those the exact masks leave) and the config
    changes its refit runs with."""
    if choice == "exact masks":
        return free, {}
    changes = {"refit_outline_mse": OUTLINE_MSE if choice.endswith("outline test") else None,
               "refit_disagree_mse": DISAGREE_MSE if choice.endswith("disagreement test") else None,
               "refit_residual_rounds": int(choice.endswith("residual round"))}
    keep = trained.kept_rays(**changes)
    return (keep & free if choice.endswith("less moving rays") else keep), changes


def run_rows(run: Path) -> list[str]:
    """One table row per choice of rays for the run at ``run``."""
    trained, exact = opened_run(run, "train it first (see this script's docs)")
    psnr = json.loads((run / "metrics.json").read_text())["psnr"]
    seed = trained.cfg.seed
    free = free_rays(trained, exact)
    score = refit_scorer(trained, exact, BOX, HIGH_CONTRAST)
    rows = []
    for choice in CHOICES:
        keep, changes = rays_of(trained, free, choice)
        t0 = time.perf_counter()
        field = trained.refit(keep=keep, progress=True, **changes)
        seconds = time.perf_counter() - t0
        rows.append(f"| {seed} | {psnr:.2f} | {choice} | {100 * keep.mean():.1f} | {int((keep & ~free).sum())} | "
                    f"{int((free & ~keep).sum())} | {seconds:.0f} | {score_cells(score(field))} |")
        print(rows[-1], flush=True)
    return rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", default=RUNS, help="finished 2000-step HP runs of the built-in dynamic scene")
    p.add_argument("--out", default="experiments/results/static_split")
    args = p.parse_args(argv)
    lines = ["The static planes of trainings of the 2000-step HP run refitted on four choices of training rays; "
             f"the outline test at MSE {OUTLINE_MSE:g}. `moving kept`: kept rays that show moving content, "
             "`still dropped`: rays of still content left out, both against the exact masks. Absent %: colour / "
             "depth.", "",
             "| seed | test PSNR | rays | kept % | moving kept | still dropped | refit s | still PSNR vs exact | "
             f"absent % | spinning box: absent % | absent % (colour), contrast {HIGH_CONTRAST:g} and more (pixels) |",
             "|" + "---|" * 11]
    for run in args.runs:
        lines += run_rows(Path(run))
    out = Path(args.out) / "refit_outline.md"
    out.write_text("\n".join(lines) + "\n")
    print(out.read_text())


if __name__ == "__main__":
    main()
