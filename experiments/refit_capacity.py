"""Does a bigger or smoother static refit remove more of the moving content? The refit, one setting varied.

``bench_static_split.py``'s reference ``refit, exact masks`` trains the static planes on the training
rays that the exact scene shows free of moving content: the best any choice of rays can do. What it
still fails of the colour test is the static field's reconstruction of what lies behind the moving
content, which the training frames show rarely. This script refits it again with one setting changed
at a time, to see whether that reconstruction is limited by the field's size or its smoothness, then
refits the ``refit`` split itself (the rays it chooses, by the weight and agreement tests alone: as this table
was made, before the residual round, ``refit_residual_rounds`` = 0) with the change that helps:

* ``none``: the run's refit settings (``refit_steps``, ``refit_lr``, ``plane_tv``), as the bench;
* ``planes x2``: every plane resampled to 2N - 1 points along each space axis before the refit (corners
  aligned, so the field is the same function when the refit starts);
* ``plane TV x10``, ``plane TV x100``: the plane TV weight of the refit (``refit_plane_tv``) times 10 or 100.

It scores the 20 test views of the bench's 2000-step HP run (trained by ``bench_static_split.py``, which
must have run first) as the bench does: still PSNR against the exact images, absent % by colour and by
depth, overall and for the spinning box, and the colour test where the contrast between the object and
what lies behind it is 0.5 or more (:func:`frugal_jax.metrics.split.absent_by_contrast`).

Writes ``<out>/refit_capacity.md`` (about 55 minutes on 2 cores: six refits).

    python experiments/refit_capacity.py
"""

from __future__ import annotations

import time

import equinox as eqx

from bench_static_split import finished_run, free_rays, refit_scorer

RUN = "dynamic-hp-2000"
BOX = "spinning_box"
HIGH_CONTRAST = 0.5  # an edge of frugal_jax.metrics.split.CONTRAST_EDGES


def space_resampled(field, factor: int):
    """A plane field with every plane resampled to ``factor`` (N - 1) + 1 points along its space axes, corners
    aligned (the time axis of a space-time plane is kept): the same function on finer planes."""
    from frugal_jax.fields.grid import resize_plane
    from frugal_jax.fields.planes import time_plane_ids

    moving = set(time_plane_ids(field.axes))

    def finer(n):
        return factor * (n - 1) + 1

    planes = tuple(tuple(resize_plane(p, finer(p.shape[0]), p.shape[1] if i in moving else finer(p.shape[1]))
                         for i, p in enumerate(scale)) for scale in field.planes)
    return eqx.tree_at(lambda f: f.planes, field, planes)


#: (rays, change): the refit trains on the exact masks' rays or those the refit split chooses; the change is
#: one of: none, planes resampled to 2N - 1 points per space axis, or plane TV weight times a factor.
VARIANTS = (("exact masks", "none"), ("exact masks", "planes x2"), ("exact masks", "plane TV x10"),
            ("exact masks", "plane TV x100"), ("refit split", "none"), ("refit split", "plane TV x10"))


def refitted(trained, rays: str, change: str, free):
    """The refit of ``trained`` on the ``rays`` with the ``change`` (:data:`VARIANTS`) and its plane TV weight."""
    tv = trained.cfg.plane_tv * (float(change.rsplit("x", 1)[1]) if change.startswith("plane TV") else 1.0)
    static = space_resampled(trained.moving_content()[1], 2) if change == "planes x2" else None
    return trained.refit(keep=free if rays == "exact masks" else None, static=static, progress=True,
                         refit_plane_tv=tv, refit_residual_rounds=0), tv


def percents(pair) -> str:
    """A (colour, depth) pair of shares as ``colour / depth`` in percent."""
    return " / ".join(f"{100 * v:.1f}" for v in pair)


def score_cells(s: dict) -> str:
    """The table cells of a :func:`bench_static_split.refit_scorer` score: still PSNR, absent % overall and for
    the :data:`BOX`, and the colour test at high contrast with its pixel count."""
    return (f"{s['still_psnr']:.2f} | {percents(s['absent'])} | {percents(s[f'absent_{BOX}'])} | "
            f"{100 * s['absent_high']:.1f} ({s['pixels_high']})")


def main(argv=None) -> None:
    root, trained, exact = finished_run(argv, __doc__, RUN)
    free = free_rays(trained, exact)
    score = refit_scorer(trained, exact, BOX, HIGH_CONTRAST)
    lines = [f"`{RUN}`'s static split refitted with one setting changed at a time, on the rays the exact masks of "
             "the moving content leave (the best any choice of rays can do) or on those the refit split chooses. "
             "Absent %: colour / depth.", "",
             "| rays | change | plane TV | refit s | still PSNR vs exact | absent % | spinning box: absent % | "
             f"absent % (colour), contrast {HIGH_CONTRAST:g} and more (pixels) |", "|" + "---|" * 8]
    for rays, change in VARIANTS:
        t0 = time.perf_counter()
        field, tv = refitted(trained, rays, change, free)
        seconds = time.perf_counter() - t0
        lines.append(f"| {rays} | {change} | {tv:g} | {seconds:.0f} | {score_cells(score(field))} |")
        print(lines[-1], flush=True)
    (root / "refit_capacity.md").write_text("\n".join(lines) + "\n")
    print((root / "refit_capacity.md").read_text())


if __name__ == "__main__":
    main()
