"""Static / dynamic split of WavePlanes on the built-in dynamic scene: which static render works.

Trains WavePlanes (HP, ``--preset fast``) on the ``dynamic`` scene for each step count with
``frugal-jax train``, each in its own process, into ``<out>/runs/`` (finished runs are skipped).
Then for each run and each static split (:data:`frugal_jax.methods.waveplanes.STATIC_SPLITS`:
``identity``, the paper's zeroed space-time coefficients; the temporal ``median`` / ``mean`` of
each space-time plane; ``masked``, the median planes without the voxels whose alpha changes
over time and with the full field around them at the time that content is away,
:mod:`frugal_jax.fields.moving`; ``refit``, the median planes without those voxels with their space
planes and decoder trained again on the training rays that see only still content, chosen by the weight
and agreement tests and revised by a residual round, :mod:`frugal_jax.methods.static_refit`), scores
the static render of the 20 test views against the exact scene (:func:`frugal_jax.metrics.split.static_split_scores`):

* still PSNR: static render against the full render on pixels that show no moving object, and
  against the exact image there (with the full render's own PSNR there for comparison);
* rendered: the share of moving-object pixels where the full render shows the object (it is
  closer to the exact image than to the exact static image): only there can a split remove it;
* absent (colour): the share of those pixels where the static render is closer to the exact static
  image, counted only where what lies behind the object, static surface or background, was seen in
  some training frame (:func:`frames_seeing`: the slab under the spinning box is hidden in every
  frame, so no split can know its colour); overall and for each moving object (the flying sphere translates, the
  spinning box turns in place, the pulsing sphere changes size and colour in place);
* absent (depth), on every moving-object pixel: where the rays end
  (:func:`frugal_jax.metrics.split.depth_absent`): among the pixels where the full render's depth
  is the object's, the share where the static render's depth is the exact static depth's.

A second table scores each static render against the field itself instead of the exact scene
(:func:`object_free_reference`, :func:`frugal_jax.metrics.split.own_reference_scores`): the full render
at the times the moving content is elsewhere. It
separates what the split leaves of the moving content from what the field gets wrong behind it.

On each configuration's longest run, three more rows are references for the refit split
(:func:`reference_refits`): the refit on the rays the weight test keeps, without the agreement with the
other views; on the training rays the exact scene shows free of moving content; and on every
training ray with the exact static colour. The second is the best any choice of rays can do; the
third leaves only the static field's own reconstruction error.

A third table splits the colour test of the masked and refit splits and of those references by how
many training frames saw what lies behind the object (:func:`frames_seeing`): where that is a few
frames, the field has little to reconstruct it from.

Writes ``<out>/static_split.{md,csv}``, ``<out>/static_split.png`` and ``<out>/static_split_failures.png``
(the test views where the refit split fails the colour test most, cropped, failing pixels marked).

    python experiments/bench_static_split.py                     # HP, 500 and 2000 steps (about 60 min)
    python experiments/bench_static_split.py --configs hp zam --steps 2000   # HP against ZAM fusion
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from bench_dynamic import CONFIGS, open_with_exact_scene, run_dir, run_one
from benchlib import plot_image_grid, write_csv

COMMON = {"batch_rays": 1024, "ndc_samples": 64}
#: References for the refit split, on each configuration's longest run (:func:`reference_refits`).
REFERENCES = ("refit, weight test only", "refit, exact masks", "refit, clean images")
SPLITS_BY_FRAMES = ("masked", "refit", *REFERENCES)  # the rows whose colour test the third table splits by frame count
FAILURES_OF = "refit"  # the split whose failing pixels static_split_failures.png shows


def object_masks(exact, ids) -> dict:
    """label -> (N, H, W) bool: pixels of test views ``ids`` whose first hit is that moving object."""
    from frugal_jax.data.synthetic.dynamic import moving_first_hits

    spec_at, h, w = exact.meta["spec_at"], exact.height, exact.width
    return {label: np.stack([moving_first_hits(spec_at(float(exact.times[v])), exact.intrinsics[v], exact.c2w[v], h, w,
                                               labels=(label,)) for v in ids])
            for label in exact.meta["moving_labels"]}


def frames_seeing(exact, ids, train_ids, mask) -> np.ndarray:
    """(N, H, W) int: for the ``mask`` pixels of views ``ids``, in how many training frames the static
    surface their centre ray meets without the moving objects (exact static depth) is in the image and
    first hit, at that frame's time; ``len(train_ids)`` where that ray misses (the background colour
    is given), 0 off the mask."""
    from frugal_jax import cameras
    from frugal_jax.data.synthetic.render import trace

    h, w = exact.height, exact.width
    specs = {int(j): exact.meta["spec_at"](float(exact.times[j])) for j in train_ids}
    out = np.zeros((len(ids), h, w), int)
    for n, v in enumerate(ids):
        o, d = cameras.pixel_rays(exact.intrinsics[v], exact.c2w[v], cameras.pixel_centers(h, w))
        depth = exact.meta["static_depth"][v].astype(np.float64)
        pick = mask[n] & (depth > 0)
        p = o[pick] + d[pick] * depth[pick][:, None]
        count = np.zeros(len(p), int)
        for j, spec in specs.items():
            uv, z = cameras.project(p, exact.intrinsics[j], exact.c2w[j])
            framed = (z > 0) & np.all((uv >= 0) & (uv < [w, h]), axis=-1)
            eye = exact.c2w[j][:3, 3]
            dist = np.linalg.norm(p - eye, axis=-1)
            first = trace(spec, np.broadcast_to(eye, p.shape), (p - eye) / dist[:, None]).t
            count += framed & (first >= dist - 1e-3)  # 1 mm: depths are stored as float32
        out[n][pick] = count
        out[n][mask[n] & ~(depth > 0)] = len(specs)
    return out


@dataclasses.dataclass(frozen=True)
class TestTruth:
    """The exact scene at a run's test views ``ids``: images ``gt`` and static images ``gt_static`` (N, H, W, 3),
    the moving-object ``mask`` (N, H, W), opaque ``depths`` (exact static, exact; a miss counts as the far
    bound) and :func:`frames_seeing` of the mask's pixels."""

    ids: np.ndarray
    gt: np.ndarray
    gt_static: np.ndarray
    mask: np.ndarray
    depths: tuple
    frames: np.ndarray

    @property
    def counted(self) -> np.ndarray:
        """The moving pixels the colour test counts: what lies behind them was seen in some training frame."""
        return self.mask & (self.frames > 0)

    @classmethod
    def of(cls, trained, exact) -> "TestTruth":
        from frugal_jax.metrics.split import opaque_depth

        ids = trained.scene.test_ids
        mask = exact.meta["moving_mask"][ids]
        depths = tuple(opaque_depth(d, d > 0, exact.far) for d in (exact.meta["static_depth"][ids], exact.depth[ids]))
        return cls(ids, exact.images[ids], exact.meta["static_images"][ids], mask, depths,
                   frames_seeing(exact, ids, trained.scene.train_ids, mask))


FRAME_BINS = ((1, 3), (4, 7), (8, 15), (16, 31), (32, None))  # training frames that saw what lies behind


def _bin_key(lo: int, hi: int | None) -> str:
    return f"{lo}" if hi == lo else (f"{lo}+" if hi is None else f"{lo}-{hi}")


def absent_by_frames(still, full, gt_static, gt, mask, frames) -> dict:
    """The colour test's absent share (among pixels where the full render shows the object) and the
    pixel count, for the ``mask`` pixels grouped by :data:`FRAME_BINS` of ``frames``."""
    from frugal_jax.metrics.split import static_split_scores

    out = {}
    for lo, hi in FRAME_BINS:
        group = mask & (frames >= lo) & (frames <= (hi if hi is not None else frames.max()))
        key = _bin_key(lo, hi)
        s = static_split_scores(still, full, gt_static, gt, group)
        out[f"absent_frames_{key}"] = s["moving_absent_where_rendered"]
        out[f"pixels_frames_{key}"] = int(group.sum())
    return out


def object_free_reference(trained, exact, ids, times: int = 16) -> np.ndarray:
    """(N, H, W, 3): for test views ``ids``, the full render's median colour over the ``times`` evenly spread
    times at which, from the view's camera, the exact scene shows no moving object at the pixel or its 8
    neighbours; NaN where there is no such time. It is what the trained field itself shows where the
    moving content is not, so a static render scored against it is judged without the field's own
    reconstruction error."""
    from scipy import ndimage

    from frugal_jax.data.synthetic.dynamic import moving_first_hits

    h, w = exact.height, exact.width
    out = np.full((len(ids), h, w, 3), np.nan)
    for n, v in enumerate(ids):
        renders, free = [], []
        for t in np.linspace(0.0, 1.0, times):
            hit = moving_first_hits(exact.meta["spec_at"](float(t)), exact.intrinsics[v], exact.c2w[v], h, w)
            free.append(~ndimage.binary_dilation(hit, structure=np.ones((3, 3), bool)))
            renders.append(np.clip(trained.render_view(int(v), time=float(t))["rgb"], 0, 1))
        free, renders = np.stack(free), np.stack(renders)
        some = free.any(0)
        out[n][some] = np.nanmedian(np.where(free[..., None], renders, np.nan)[:, some], axis=0)
    return out


def view_renders(trained, ids, far: float, field=None) -> tuple[np.ndarray, np.ndarray]:
    """The views ``ids`` of ``trained`` rendered with ``field`` (default its own): colours clipped to [0, 1]
    (N, H, W, 3) and where the rays end, a miss counting as ``far`` (N, H, W)."""
    from frugal_jax.metrics.split import opaque_depth

    outs = [trained.render_view(int(v), field=field) for v in ids]
    return (np.clip(np.stack([o["rgb"] for o in outs]), 0, 1),
            np.stack([opaque_depth(o["depth"], o["opacity"], far) for o in outs]))


def refit_scorer(trained, exact, group: str = "spinning_box", high_contrast: float = 0.5):
    """``score(field) -> dict`` of a static field of ``trained`` on its test views, as the refit studies report it:
    ``still_psnr`` against the exact images off the moving content, ``absent`` and ``absent_<group>``
    ((colour, depth) shares, overall and for the moving object ``group``, as in :func:`split_row`), and
    ``absent_high`` / ``pixels_high``: the colour test where the contrast between the object and what lies
    behind it is ``high_contrast`` or more (an edge of :data:`frugal_jax.metrics.split.CONTRAST_EDGES`)."""
    from frugal_jax.metrics.split import absent_by_contrast, depth_absent, pooled_masked_psnr, static_split_scores

    truth, far = TestTruth.of(trained, exact), exact.far
    ids, gt, gt_static, mask, gt_depths, counted = (truth.ids, truth.gt, truth.gt_static, truth.mask, truth.depths,
                                                    truth.counted)
    in_group = object_masks(exact, ids)[group]
    full, full_depth = view_renders(trained, ids, far)

    def absent(still, still_depth, where):
        colour = static_split_scores(still, full, gt_static, gt, counted & where)["moving_absent_where_rendered"]
        depth = depth_absent(still_depth, full_depth, *gt_depths, mask & where)["depth_absent_where_rendered"]
        return colour, depth

    def score(field) -> dict:
        still, still_depth = view_renders(trained, ids, far, field)
        high = absent_by_contrast(still, full, gt_static, gt, counted)[high_contrast]
        return {"still_psnr": pooled_masked_psnr(still, gt, ~mask), "absent": absent(still, still_depth, True),
                f"absent_{group}": absent(still, still_depth, in_group), "absent_high": high["absent"],
                "pixels_high": high["pixels"]}

    return score


def finished_run(argv, doc: str, name: str):
    """For a script that scores one of this bench's runs: its ``--out`` folder (parsed from ``argv``, described
    by ``doc``) and the run ``name`` there with the exact scene (:func:`bench_dynamic.open_with_exact_scene`).
    Refuses with a clear message when the bench has not finished that run."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="experiments/results/static_split")
    root = Path(p.parse_args(argv).out)
    return (root, *opened_run(root / "runs" / name, "train it first with experiments/bench_static_split.py"))


def opened_run(run: Path, hint: str):
    """:func:`bench_dynamic.open_with_exact_scene` of the run at ``run``; refuses with ``hint`` (how to train it)
    when that run has not finished."""
    if not (run / "metrics.json").is_file():
        raise SystemExit(f"{run}: no finished run; {hint}")
    return open_with_exact_scene(run)


def free_rays(trained, exact) -> np.ndarray:
    """(M,) bool, one per training ray of ``trained`` (``trained.rays``): the rays whose pixel the exact masks
    show free of moving content (no sub-pixel ray meets a moving object)."""
    return ~exact.meta["moving_mask"][np.asarray(trained.scene.train_ids)].reshape(-1)


def reference_refits(trained, exact, names=REFERENCES) -> dict:
    """{:data:`REFERENCES` name: field}: references for the refit split's scores, its space planes and decoder
    trained with the run's refit settings (``PlaneRun.refit``) on other choices of rays: those the weight
    test keeps, without the agreement with the other views and the residual round (``weight test only``);
    then two that no split can know: the training rays whose pixel the exact scene shows free of moving
    content (``exact masks``: the best any choice of rays can do), and every training ray coloured by the exact static
    image (``clean images``: what lies behind the moving content is given too, so what fails is the
    static field's own reconstruction error). ``names``: which of them to refit (all by default)."""
    train = np.asarray(trained.scene.train_ids)
    free = free_rays(trained, exact)
    clean = {**trained.rays, "rgb": exact.meta["static_images"][train].reshape(-1, 3).astype(np.float32)}
    refits = {REFERENCES[0]: lambda: trained.refit(progress=True, refit_agree_mse=None, refit_residual_rounds=0),
              REFERENCES[1]: lambda: trained.refit(keep=free, progress=True),
              REFERENCES[2]: lambda: trained.refit(rays=clean, keep=np.ones_like(free), progress=True)}
    return {name: refits[name]() for name in names}


def split_row(still, full, gt_static, gt, mask, seen, depths, per_object, reference) -> dict:
    """Colour and depth scores of one static render against the full one (see the module docs):
    ``seen``: :func:`frames_seeing` > 0, ``depths`` = (static render, full render, exact static,
    exact) opaque depths, ``reference`` from :func:`object_free_reference`."""
    from frugal_jax.metrics.split import depth_absent, own_reference_scores, pooled_masked_psnr, static_split_scores

    s = static_split_scores(still, full, gt_static, gt, mask)
    still_psnr = s["still_psnr"]
    s = static_split_scores(still, full, gt_static, gt, mask & seen)
    d = depth_absent(*depths, mask)
    row = {"still_psnr": still_psnr, "still_psnr_exact": pooled_masked_psnr(still, gt, ~mask),
           "full_still_psnr_exact": pooled_masked_psnr(full, gt, ~mask), "moving_seen": float(seen[mask].mean()),
           "moving_rendered": s["moving_rendered"],
           "absent": s["moving_absent_where_rendered"], "depth_rendered": d["depth_rendered"],
           "depth_absent": d["depth_absent_where_rendered"],
           **own_reference_scores(still, full, reference, gt_static, gt, mask, seen)}
    for label, m in per_object.items():
        s = static_split_scores(still, full, gt_static, gt, m & seen)
        row[f"seen_{label}"] = float(seen[m].mean())
        row[f"rendered_{label}"], row[f"absent_{label}"] = s["moving_rendered"], s["moving_absent_where_rendered"]
        row[f"depth_absent_{label}"] = depth_absent(*depths, m)["depth_absent_where_rendered"]
        own = own_reference_scores(still, full, reference, gt_static, gt, m, seen)
        row.update({f"{key}_{label}": value for key, value in own.items()})
    return row


def failure_crops(still, full, gt, gt_static, counted, n_views: int = 4, margin: int = 5) -> tuple[list, list]:
    """Crops of the ``n_views`` test views with the most ``counted`` pixels the colour test fails
    (:func:`frugal_jax.metrics.split.moving_left`), around those pixels: the exact image, the exact static
    image, the full render, the static render and the static render with those pixels in magenta; and a
    label per row."""
    from frugal_jax.metrics.split import moving_left

    failed = moving_left(still, full, gt_static, gt, counted)
    rows, labels = [], []
    for v in np.argsort(-failed.sum((1, 2)), kind="stable")[:n_views]:
        if not failed[v].any():
            break
        ys, xs = np.nonzero(failed[v])
        box = (slice(max(ys.min() - margin, 0), ys.max() + margin + 1),
               slice(max(xs.min() - margin, 0), xs.max() + margin + 1))
        marked = still[v].copy()
        marked[failed[v]] = (1.0, 0.0, 1.0)
        rows.append(tuple(img[box] for img in (gt[v], gt_static[v], full[v], still[v], marked)))
        labels.append(f"test view {v}: {int(failed[v].sum())} px")
    return rows, labels


def score_run(run: Path, splits, references: bool = False) -> tuple[list[dict], dict, tuple]:
    """Rows of scores per static split (then per :func:`reference_refits` field with ``references``), the renders
    {name: (N, H, W, 3)} of the first 3 test views, and the :func:`failure_crops` of the :data:`FAILURES_OF`
    split (empty if it is not among ``splits``)."""
    from frugal_jax.metrics import psnr

    trained, exact = open_with_exact_scene(run)
    truth, far = TestTruth.of(trained, exact), exact.far
    ids, gt, gt_static, mask, gt_depths, frames = (truth.ids, truth.gt, truth.gt_static, truth.mask, truth.depths,
                                                   truth.frames)
    per_object = object_masks(exact, ids)
    seen = frames > 0
    reference = object_free_reference(trained, exact, ids)

    def render(field=None):
        return view_renders(trained, ids, far, field)

    full, full_depth = render()
    psnr_full = float(np.mean([psnr(f, g) for f, g in zip(full, gt)]))
    rows, pictures, failures = [], {"ground truth": gt[:3], "full render": full[:3]}, ([], [])

    def score(split, field):
        nonlocal failures
        still, still_depth = render(field)
        scores = split_row(still, full, gt_static, gt, mask, seen, (still_depth, full_depth, *gt_depths), per_object,
                           reference)
        by_frames = {f"{label}_{k}": v for label, m in (("all", mask), *per_object.items())
                     for k, v in absent_by_frames(still, full, gt_static, gt, m, frames).items()}
        rows.append({"run": run.name, "steps": trained.step, "psnr": psnr_full, "split": split, **scores,
                     **by_frames})
        if split in splits:
            pictures[f"static: {split}"] = still[:3]
        if split == FAILURES_OF:
            failures = failure_crops(still, full, gt, gt_static, mask & seen)

    for split in splits:
        if split == "refit":
            trained.refitted_static(progress=True)  # minutes: show them
        score(split, trained.static_field(split))
    for name, field in (reference_refits(trained, exact) if references else {}).items():
        score(name, field)
    pictures["exact static"] = gt_static[:3]
    return rows, pictures, failures


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f}"


def write_table(rows: list[dict], labels, out: Path) -> None:
    write_csv(rows, out / "static_split.csv")
    head = ("| run | steps | PSNR | static split | still PSNR vs full / exact (full render vs exact) | behind seen % | shown % | absent % colour / depth | "
            + " | ".join(f"{label}: absent % colour / depth (behind seen %)" for label in labels) + " |")
    lines = [head, "|" + "---|" * (8 + len(labels))]
    for r in rows:
        per = " | ".join(f"{_pct(r[f'absent_{label}'])} / {_pct(r[f'depth_absent_{label}'])} "
                         f"({_pct(r[f'seen_{label}'])})" for label in labels)
        lines.append(f"| {r['run']} | {r['steps']} | {r['psnr']:.2f} | {r['split']} | {r['still_psnr']:.2f} / "
                     f"{r['still_psnr_exact']:.2f} ({r['full_still_psnr_exact']:.2f}) | "
                     f"{_pct(r['moving_seen'])} | {_pct(r['moving_rendered'])} | "
                     f"{_pct(r['absent'])} / {_pct(r['depth_absent'])} | {per} |")
    lines += ["", "Against the field's own render at the times the moving content is elsewhere: absent % "
              "(the reference's own absent % against the exact images, share of pixels with a reference %)", "",
              "| run | static split | all | " + " | ".join(labels) + " |", "|" + "---|" * (3 + len(labels))]
    for r in rows:
        own = [f"{_pct(r[f'absent_own{k}'])} ({_pct(r[f'reference_absent{k}'])}, {_pct(r[f'with_reference{k}'])})"
               for k in ["", *(f"_{label}" for label in labels)]]
        lines.append(f"| {r['run']} | {r['split']} | " + " | ".join(own) + " |")
    keys = [_bin_key(lo, hi) for lo, hi in FRAME_BINS]
    lines += ["", "Absent % (colour) by the number of training frames that saw what lies behind the object "
              "(pixels in the group)", "",
              "| run | static split | object | " + " | ".join(f"{k} frames" for k in keys) + " |",
              "|" + "---|" * (3 + len(keys))]
    for r in rows:
        if r["split"] not in SPLITS_BY_FRAMES:
            continue
        for label in ("all", *labels):
            cells = [f"{_pct(r[f'{label}_absent_frames_{k}'])} ({r[f'{label}_pixels_frames_{k}']})" for k in keys]
            lines.append(f"| {r['run']} | {r['split']} | {label} | " + " | ".join(cells) + " |")
    (out / "static_split.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> None:
    from frugal_jax.data.synthetic.dynamic import MOVING_LABELS
    from frugal_jax.methods.waveplanes import STATIC_SPLITS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="experiments/results/static_split")
    p.add_argument("--steps", type=int, nargs="+", default=[500, 2000])
    p.add_argument("--configs", nargs="+", default=["hp"], choices=[k for k in CONFIGS if k.startswith(("hp", "z"))],
                   help="WavePlanes configurations of bench_dynamic.py to train (fusion, levels, L1)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for every run, also named in the run directory (e.g. n_features=32)")
    args = p.parse_args(argv)
    overrides = dict(kv.split("=", 1) for kv in args.set)
    tag = "".join(f"-{k}{v}" for k, v in overrides.items())
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    rows, pictures, failures = [], {}, ([], [])
    for config in args.configs:
        for steps in args.steps:
            run_one(root, "dynamic", config, steps, {**COMMON, **overrides}, suffix=f"{tag}-{steps}")
            run_rows, run_pictures, run_failures = score_run(run_dir(root, "dynamic", config, f"{tag}-{steps}"),
                                                             STATIC_SPLITS, references=steps == max(args.steps))
            rows += run_rows
            if config == args.configs[0]:
                pictures, failures = run_pictures, run_failures
    write_table(rows, MOVING_LABELS, root)
    names = list(pictures)
    plot_image_grid([tuple(pictures[n][i] for n in names) for i in range(3)], names, root / "static_split.png",
                    panel_size=(2.0, 2.2))  # the first configuration's longest run, first 3 test views
    if failures[0]:  # where the first configuration's longest run fails the colour test with the FAILURES_OF split
        plot_image_grid(failures[0], ["exact", "exact static", "full render", f"static: {FAILURES_OF}", "failed (magenta)"],
                        root / "static_split_failures.png", panel_size=(2.0, 2.2), row_labels=failures[1])
    print((root / "static_split.md").read_text())


if __name__ == "__main__":
    main()
