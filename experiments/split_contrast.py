"""Where the refit static split fails the colour test: by the contrast between the moving object and
what lies behind it.

The colour test of ``bench_static_split.py`` counts a moving-object pixel as absent when the static
render is nearer the exact static image than the exact image. Where the object has nearly the colour
of what lies behind it, a static render that is a little off fails without showing the object. This
script bins those pixels by that contrast (:func:`frugal_jax.metrics.split.absent_by_contrast`): in the
high bins a render fails only when it is far off the static colour (a render within half the contrast
of the static colour always passes).

It scores the 20 test views of the bench's 2000-step HP run (trained by ``bench_static_split.py``,
which must have run first) with the ``refit`` split and the two refits on exact data of
:func:`bench_static_split.reference_refits` (exact masks: the best any choice of rays can do; clean
images: only the static field's own reconstruction error is left), over the pixels the colour test
counts (the full render shows the object and what lies behind it was seen in training). It also gives
the full render's own error on the pixels with no moving object, to set the bins against.

Writes ``<out>/split_contrast.md`` (about 30 minutes on 2 cores: four refits, one to choose the split's rays).

    python experiments/split_contrast.py
"""

from __future__ import annotations

import numpy as np

from bench_static_split import REFERENCES, TestTruth, finished_run, object_masks, reference_refits, view_renders

RUN = "dynamic-hp-2000"
SPLITS = ("refit", REFERENCES[1], REFERENCES[2])


def _cell(b: dict) -> str:
    return "-" if b["absent"] is None else f"{100 * b['absent']:.1f} ({b['pixels']})"


def main(argv=None) -> None:
    from frugal_jax.metrics.split import absent_by_contrast

    root, trained, exact = finished_run(argv, __doc__, RUN)
    truth = TestTruth.of(trained, exact)
    ids, gt, gt_static, mask, counted = truth.ids, truth.gt, truth.gt_static, truth.mask, truth.counted
    groups = {"all": counted, **{label: counted & m for label, m in object_masks(exact, ids).items()}}

    def render(field=None):
        return view_renders(trained, ids, exact.far, field)[0]

    full = render()
    trained.refitted_static(progress=True)
    fields = {"refit": trained.static_field("refit"), **reference_refits(trained, exact, names=SPLITS[1:])}
    error = np.linalg.norm(full - gt, axis=-1)[~mask]
    lines = [f"Colour test of `{RUN}`'s static renders by contrast |exact - exact static| (RGB distance): "
             "absent % (pixels). The full render's error on pixels with no moving object: "
             + ", ".join(f"p{q} {np.percentile(error, q):.3f}" for q in (50, 90, 95, 99)) + ".", ""]
    edges = None
    for split in SPLITS:
        still = render(fields[split])
        for label, group in groups.items():
            bins = absent_by_contrast(still, full, gt_static, gt, group)
            if edges is None:
                edges = list(bins)
                ends = [*(f"{hi:g}" for hi in edges[1:]), "inf"]
                lines += ["| static split | object | " + " | ".join(f"{lo:g} to {hi}" for lo, hi in zip(edges, ends))
                          + " |", "|" + "---|" * (2 + len(edges))]
            lines.append(f"| {split} | {label} | " + " | ".join(_cell(bins[lo]) for lo in edges) + " |")
    (root / "split_contrast.md").write_text("\n".join(lines) + "\n")
    print((root / "split_contrast.md").read_text())


if __name__ == "__main__":
    main()
