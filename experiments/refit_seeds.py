"""How far is the refit split from the exact masks, over refit seeds? The refit's own spread, measured.

``refit_outline.py`` found that the refit split's scores move by 1 to 2 points when a hundred or so of its
training rays change, and by 0.5 with another refit seed on the same rays. A gap between the split and the
refit on the exact masks of the moving content (the best any choice of rays can do) means something only
beside that spread. For each given run of ``bench_static_split.py``'s 2000-step HP configuration (by
default the bench's run and the second training of ``refit_outline.py``), this script refits the static
planes with each refit seed (the seed of the refit's ray batches and jitter; the run's config otherwise)
on each choice of rays:

* ``refit split``: the rays the split keeps without its residual round
  (:meth:`frugal_jax.methods.waveplanes.PlaneRun.kept_rays` with ``refit_residual_rounds`` = 0);
* ``exact masks``: the training rays the exact scene shows free of moving content;
* with ``--choices``, any other choice of ``refit_outline.py`` (:data:`refit_outline.CHOICES` and
  :data:`refit_outline.MORE_CHOICES`), e.g. ``refit split less moving rays``: what the moving rays the split
  keeps cost, over the seeds; ``refit split, disagreement test``: the split with its disagreement test on;
  ``refit split, residual round``: the split's rays revised by a refit on them.

It scores the 20 test views as ``refit_capacity.py`` does, one row per refit, then gives per run and
choice the mean and the range over the seeds, and the split's mean minus the exact masks' mean, and per
run and choice the kept rays that show moving content and the rays of still content dropped. Writes
``<out>/<table>`` (default ``refit_seeds.md``) after every refit (about 7 minutes a refit on 2 cores: 12 by
default; a residual round refits once more to choose the rays).

    python experiments/refit_seeds.py
    python experiments/refit_seeds.py --runs experiments/results/static_split_seed1/runs/dynamic-hp-2000 \\
        --choices "refit split less moving rays" --table refit_seeds_less_moving.md
    python experiments/refit_seeds.py --choices "refit split, disagreement test" --table refit_seeds_disagree.md
    python experiments/refit_seeds.py --choices "refit split, residual round" --table refit_seeds_residual.md
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bench_static_split import free_rays, opened_run, refit_scorer
from refit_capacity import BOX, HIGH_CONTRAST, score_cells
from refit_outline import CHOICES as OUTLINE_CHOICES
from refit_outline import MORE_CHOICES
from refit_outline import RUNS, rays_of

CHOICES = ("refit split", "exact masks")
SEEDS = (0, 1, 2)
#: The scores the summary averages: (label, key of a refit_scorer score, index in a (colour, depth) pair or None).
MEASURES = (("absent % colour", "absent", 0), ("absent % depth", "absent", 1),
            (f"{BOX}: absent % colour", f"absent_{BOX}", 0), (f"{BOX}: absent % depth", f"absent_{BOX}", 1),
            (f"absent % colour, contrast {HIGH_CONTRAST:g} and more", "absent_high", None))


def measure(score: dict, key: str, index: int | None) -> float:
    """One of :data:`MEASURES` of a score, in percent."""
    value = score[key] if index is None else score[key][index]
    return 100 * float(value)


def summary_lines(scores: dict) -> list[str]:
    """Per (training seed, choice) of ``scores`` ({(seed, psnr, choice): [score per refit seed]}): the mean and the
    range of each of :data:`MEASURES`; then per training the split's mean minus the exact masks'."""
    heads = [label for label, _, _ in MEASURES]
    lines = ["| seed (test PSNR) | rays | refits | " + " | ".join(heads) + " |", "|" + "---|" * (3 + len(heads))]
    means = {}
    for (seed, psnr, choice), runs in scores.items():
        cells = []
        for _, key, index in MEASURES:
            values = np.array([measure(s, key, index) for s in runs])
            means[seed, psnr, choice, key, index] = values.mean()
            cells.append(f"{values.mean():.1f} ({values.min():.1f} to {values.max():.1f})")
        lines.append(f"| {seed} ({psnr:.2f}) | {choice} | {len(runs)} | " + " | ".join(cells) + " |")
    for seed, psnr in dict.fromkeys((s, p) for s, p, _ in scores):
        if all((seed, psnr, c) in scores for c in CHOICES):
            gaps = [means[seed, psnr, CHOICES[0], k, i] - means[seed, psnr, CHOICES[1], k, i] for _, k, i in MEASURES]
            lines.append(f"| {seed} ({psnr:.2f}) | split minus exact masks | | "
                         + " | ".join(f"{g:+.1f}" for g in gaps) + " |")
    return lines


def write(out: Path, rows: list[str], scores: dict, seeds, counts: list[str]) -> None:
    """The table file ``out`` with the refits so far and ``counts``, a row per choice of rays refitted."""
    lines = [f"The static planes of trainings of the 2000-step HP run refitted with refit seeds {list(seeds)} on "
             "choices of training rays. Absent %: colour / depth. `refit s`: wall-clock seconds on 2 cores.", "",
             "| seed | test PSNR | rays | refit seed | refit s | still PSNR vs exact | absent % | "
             f"{BOX}: absent % | absent % (colour), contrast {HIGH_CONTRAST:g} and more (pixels) |",
             "|" + "---|" * 9, *rows, "", "Mean (range) over the refit seeds:", "", *summary_lines(scores), "",
             "The rays against the exact masks: `moving kept`: kept rays that show moving content, `still dropped`: "
             "rays of still content left out.", "",
             "| seed (test PSNR) | rays | kept % | moving kept | still dropped |",
             "|---|---|---|---|---|", *counts]
    out.write_text("\n".join(lines) + "\n")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", default=RUNS, help="finished 2000-step HP runs of the built-in dynamic scene")
    p.add_argument("--seeds", nargs="+", type=int, default=SEEDS, help="refit seeds")
    p.add_argument("--choices", nargs="+", default=CHOICES, choices=OUTLINE_CHOICES + MORE_CHOICES,
                   help="choices of training rays")
    p.add_argument("--out", default="experiments/results/static_split")
    p.add_argument("--table", default="refit_seeds.md", help="file name of the table in --out")
    args = p.parse_args(argv)
    out = Path(args.out) / args.table
    rows, scores, counts = [], {}, []
    for run in map(Path, args.runs):
        trained, exact = opened_run(run, "train it first (see refit_outline.py's docs)")
        psnr = json.loads((run / "metrics.json").read_text())["psnr"]
        free = free_rays(trained, exact)
        score = refit_scorer(trained, exact, BOX, HIGH_CONTRAST)
        for choice in args.choices:
            keep, changes = rays_of(trained, free, choice)
            counts.append(f"| {trained.cfg.seed} ({psnr:.2f}) | {choice} | {100 * keep.mean():.1f} | "
                          f"{int((keep & ~free).sum())} | {int((free & ~keep).sum())} |")
            for seed in args.seeds:
                t0 = time.perf_counter()
                field = trained.refit(keep=keep, progress=True, seed=seed, **changes)
                seconds = time.perf_counter() - t0
                s = score(field)
                scores.setdefault((trained.cfg.seed, psnr, choice), []).append(s)
                rows.append(f"| {trained.cfg.seed} | {psnr:.2f} | {choice} | {seed} | {seconds:.0f} | "
                            f"{score_cells(s)} |")
                print(rows[-1], flush=True)
                write(out, rows, scores, args.seeds, counts)
    print(out.read_text())


if __name__ == "__main__":
    main()
