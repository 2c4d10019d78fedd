"""Static / dynamic split of WavePlanes on the built-in dynamic scene: which static render works.

Trains WavePlanes (HP, ``--preset fast``) on the ``dynamic`` scene for each step count with
``frugal-jax train``, each in its own process, into ``<out>/runs/`` (finished runs are skipped).
Then for each run and each static split (:data:`frugal_jax.methods.waveplanes.STATIC_SPLITS`:
``identity``, the paper's zeroed space-time coefficients; the temporal ``median`` / ``mean`` of
each space-time plane; ``masked``, the median planes without the voxels whose alpha changes
over time, :mod:`frugal_jax.fields.moving`), scores the static render of the 20 test views
against the exact scene (:func:`frugal_jax.metrics.split.static_split_scores`):

* still PSNR: static render against the full render on pixels that show no moving object;
* rendered: the share of moving-object pixels where the full render shows the object (it is
  closer to the exact image than to the exact static image): only there can a split remove it;
* absent: the share of those pixels where the static render is closer to the exact static image;
  overall and for each moving object (the flying sphere translates, the spinning box turns in
  place, the pulsing sphere changes size and colour in place).

Writes ``<out>/static_split.{md,csv}`` and ``<out>/static_split.png``.

    python experiments/bench_static_split.py                     # 500 and 2000 steps (about 25 min)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench_dynamic import open_with_exact_scene, run_dir, run_one
from benchlib import plot_image_grid, write_csv

COMMON = {"batch_rays": 1024, "ndc_samples": 64}


def object_masks(exact, ids) -> dict:
    """label -> (N, H, W) bool: pixels of test views ``ids`` whose first hit is that moving object."""
    from frugal_jax.data.synthetic.dynamic import moving_first_hits

    spec_at, h, w = exact.meta["spec_at"], exact.height, exact.width
    return {label: np.stack([moving_first_hits(spec_at(float(exact.times[v])), exact.intrinsics[v], exact.c2w[v], h, w,
                                               labels=(label,)) for v in ids])
            for label in exact.meta["moving_labels"]}


def absent_where_rendered(still, full, static_gt, full_gt, mask) -> tuple[float, float | None]:
    """(rendered share, absent share among rendered) of the masked pixels (see the module docs)."""
    from frugal_jax.metrics.split import static_split_scores

    s = static_split_scores(still, full, static_gt, full_gt, mask)
    return s["moving_rendered"], s["moving_absent_where_rendered"]


def score_run(run: Path, splits) -> tuple[list[dict], dict]:
    """Rows of scores per static split, and the renders {name: (N, H, W, 3)} of the first 3 test views."""
    from frugal_jax.metrics import psnr
    from frugal_jax.metrics.split import static_split_scores

    trained, exact = open_with_exact_scene(run)
    ids = trained.scene.test_ids
    gt, gt_static, mask = exact.images[ids], exact.meta["static_images"][ids], exact.meta["moving_mask"][ids]
    per_object = object_masks(exact, ids)
    full = np.clip(np.stack([trained.render_view(int(v))["rgb"] for v in ids]), 0, 1)
    rows, pictures = [], {"ground truth": gt[:3], "full render": full[:3]}
    for split in splits:
        field = trained.static_field(split)
        still = np.clip(np.stack([trained.render_view(int(v), field=field)["rgb"] for v in ids]), 0, 1)
        s = static_split_scores(still, full, gt_static, gt, mask)
        row = {"run": run.name, "steps": trained.step,
               "psnr": float(np.mean([psnr(f, g) for f, g in zip(full, gt)])),
               "split": split, "still_psnr": s["still_psnr"], "moving_rendered": s["moving_rendered"],
               "absent": s["moving_absent_where_rendered"]}
        for label, m in per_object.items():
            row[f"rendered_{label}"], row[f"absent_{label}"] = absent_where_rendered(still, full, gt_static, gt, m)
        rows.append(row)
        pictures[f"static: {split}"] = still[:3]
    pictures["exact static"] = gt_static[:3]
    return rows, pictures


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f}"


def write_table(rows: list[dict], labels, out: Path) -> None:
    write_csv(rows, out / "static_split.csv")
    head = ("| run | steps | PSNR | static split | still PSNR | moving shown % | absent % | "
            + " | ".join(f"absent % {label} (shown %)" for label in labels) + " |")
    lines = [head, "|" + "---|" * (7 + len(labels))]
    for r in rows:
        per = " | ".join(f"{_pct(r[f'absent_{label}'])} ({_pct(r[f'rendered_{label}'])})" for label in labels)
        lines.append(f"| {r['run']} | {r['steps']} | {r['psnr']:.2f} | {r['split']} | {r['still_psnr']:.2f} | "
                     f"{_pct(r['moving_rendered'])} | {_pct(r['absent'])} | {per} |")
    (out / "static_split.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> None:
    from frugal_jax.data.synthetic.dynamic import MOVING_LABELS
    from frugal_jax.methods.waveplanes import STATIC_SPLITS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="experiments/results/static_split")
    p.add_argument("--steps", type=int, nargs="+", default=[500, 2000])
    args = p.parse_args(argv)
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    rows, pictures = [], {}
    for steps in args.steps:
        run_one(root, "dynamic", "hp", steps, COMMON, suffix=f"-{steps}")
        run_rows, pictures = score_run(run_dir(root, "dynamic", "hp", f"-{steps}"), STATIC_SPLITS)
        rows += run_rows
    write_table(rows, MOVING_LABELS, root)
    names = list(pictures)
    plot_image_grid([tuple(pictures[n][i] for n in names) for i in range(3)], names, root / "static_split.png",
                    panel_size=(2.0, 2.2))  # the longest run's first 3 test views
    print((root / "static_split.md").read_text())


if __name__ == "__main__":
    main()
