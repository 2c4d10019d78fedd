"""Transient benchmark: Transientangelo against Neuralangelo, RegNeRF, MonoSDF and TransientNeRF.

The built-in ``transient`` scene (the object scene seen by a co-located single-photon lidar,
written in TransientNeRF's simulated layout and read back by its loader), 2 / 3 / 5 training
views x {clean, 300, 50, 10} photons per pixel x the five methods. Every run is a
``frugal-jax train`` command in its own process, into ``<out>/runs/<views>v-<photons>-<method>/``;
finished runs are skipped, so the script resumes.

Writes, like the supplement's Tables S4-S11, one Markdown table per metric (Chamfer distance with
the GT mesh scaled to extent 10, PSNR of the integrated gamma-corrected test images, masked L1
depth, transient IoU, train seconds) with methods as rows and (views, photons) as columns, in
``<out>/bench_transient.md`` (and every run in ``bench_transient.csv``); ``mesh_renders.png``
(each method's ``mesh.ply`` shaded from a test camera, per condition) and ``transients.png``
(measured against predicted transients of the brightest test pixels, Fig. S1 style).

Two references per view count, from the scene alone (no training), put the Chamfer distances in
context: the GT surface the training cameras see, exactly and nothing else; and the GT resampled,
which is what a perfect reconstruction scores with the same number of points. Every surface run's
GT-to-mesh distances are also split into the GT seen by a training camera and the GT seen by none.

    python experiments/bench_transient.py                         # the full grid (60 runs)
    python experiments/bench_transient.py --views 2 --photons 0 10  # the done-when conditions
    python experiments/bench_transient.py --tabulate-only           # tables of the finished runs, "-" elsewhere
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from benchlib import plot_image_grid, write_csv

METHODS = ("transientangelo", "neuralangelo", "regnerf", "monosdf", "transientnerf")
VIEWS = (2, 3, 5)
PHOTONS = (0, 300, 50, 10)  # 0: clean
METRICS = {"chamfer": ("Chamfer distance (GT extent 10) ↓", ".3f"),
           "chamfer_squared": ("Chamfer distance, the paper's form (squared distances, both directions summed) ↓", ".3f"),
           "completeness_seen": ("GT to mesh, on the GT seen by a training camera ↓", ".3f"),
           "completeness_unseen": ("GT to mesh, on the GT seen by no training camera ↓", ".3f"),
           "psnr": ("PSNR of integrated images ↑", ".2f"),
           "depth_l1": ("L1 depth (m) ↓", ".3f"), "transient_iou": ("Transient IoU ↑", ".3f"),
           "train_seconds": ("train seconds", ".0f")}


def condition(views: int, photons: float) -> str:
    return f"{views}v-{'clean' if not photons else f'{photons:g}ppp'}"


def run_dir(root: Path, views: int, photons: float, method: str) -> Path:
    return root / "runs" / f"{condition(views, photons)}-{method}"


def run_one(root: Path, views: int, photons: float, method: str, args) -> dict:
    """Train one configuration with the CLI in its own process (or read its finished metrics)."""
    out = run_dir(root, views, photons, method)
    if (out / "metrics.json").is_file():
        return json.loads((out / "metrics.json").read_text())
    if args.tabulate_only:
        return {}  # its table cells read "-"
    cmd = [sys.executable, "-m", "frugal_jax.cli", "train", method, "--data", "transient", "--views", str(views),
           "--width", str(args.size), "--height", str(args.size), "--steps", str(args.steps), "--preset", "fast",
           "--out", str(out), "--overwrite", "--no-progress", "--eval-every", str(max(args.steps // 4, 1))]
    if photons:
        cmd += ["--photons", f"{photons:g}"]
    for pair in args.set:
        cmd += ["--set", pair]
    print(f"== {out.name}: {' '.join(cmd[3:])}", flush=True)
    subprocess.run(cmd, check=True)  # one process per run: compiled code never piles up
    return json.loads((out / "metrics.json").read_text())


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def metric_tables(results: dict, conditions: list) -> str:
    """One Markdown table per metric: methods as rows, conditions as columns."""
    parts = []
    for key, (title, spec) in METRICS.items():
        lines = [f"**{title}**", "", "| method | " + " | ".join(condition(*c) for c in conditions) + " |",
                 "|---|" + "---|" * len(conditions)]
        for method in METHODS:
            cells = [_fmt(results.get((*c, method), {}).get(key), spec) for c in conditions]
            if any(c != "-" for c in cells):
                lines.append(f"| {method} | " + " | ".join(cells) + " |")
        parts.append("\n".join(lines))
    ratio = []
    for c in conditions:
        ta, na = results.get((*c, "transientangelo"), {}), results.get((*c, "neuralangelo"), {})
        tn = results.get((*c, "transientnerf"), {})
        if ta.get("chamfer") is not None:
            cells = [condition(*c)]
            cells.append(_fmt(ta["chamfer"] / na["chamfer"], ".3f") if na.get("chamfer") else "-")
            cells.append(_fmt(ta["chamfer"] / tn["chamfer"], ".3f") if tn.get("chamfer") else "-")
            ratio.append("| " + " | ".join(cells) + " |")
    if ratio:
        parts.append("\n".join(["**Chamfer ratios** (the done-when: <= 0.1 against Neuralangelo at 2 views clean, "
                                "< 1 against TransientNeRF at 10 ppp)", "",
                                "| condition | Transientangelo / Neuralangelo | Transientangelo / TransientNeRF |",
                                "|---|---|---|", *ratio]))
    return "\n\n".join(parts) + "\n"


def references(views: list, size: int, n_points: int = 100000) -> list:
    """Per view count, two reconstructions that need no training, scored like the runs (GT scaled to
    extent 10, ``n_points`` points a side): the GT surface the training cameras see, exactly and
    nothing else (``n_points`` seen points drawn area-uniformly), and the GT resampled."""
    from frugal_jax.data import resolve_data
    from frugal_jax.methods.surface_outputs import seen_by_training_cameras
    from frugal_jax.metrics.geometry import chamfer_scores_points, reference_scale, resampling_floor, sample_surface

    rows = []
    for v in views:
        scene = resolve_data("transient", views=v, width=size, height=size)
        gt = scene.meta["mesh"]
        seen = seen_by_training_cameras(scene, gt)
        scale = reference_scale(gt, 10.0)
        ref = sample_surface(gt, n_points, 0)
        ref_seen = seen(ref)
        candidates = sample_surface(gt, int(n_points / max(ref_seen.mean(), 0.05) * 1.2), 1)
        seen_only = candidates[seen(candidates)][:n_points] * scale
        oracle = chamfer_scores_points(seen_only, ref * scale, ref_seen)
        floor_plain, floor_squared = resampling_floor(gt, n_points)
        rows.append({"views": v, "seen_fraction": oracle["seen_fraction"], "seen_only_chamfer": oracle["chamfer"],
                     "seen_only_chamfer_squared": oracle["chamfer_squared"],
                     "seen_only_completeness_unseen": oracle["completeness_unseen"],
                     "resampled_chamfer": floor_plain, "resampled_chamfer_squared": floor_squared})
    return rows


def reference_table(rows: list, results: dict, conditions: list) -> str:
    lines = ["**References from the scene alone** (no training; Chamfer plain / squared form)", "",
             "| views | GT area seen by a training camera | only the seen GT surface, exactly | its distance on the unseen GT "
             "| the GT resampled (a perfect reconstruction) | the done-when's target: clean Neuralangelo / 10 |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        na = results.get((r["views"], 0, "neuralangelo"), {}).get("chamfer")
        target = _fmt(na / 10 if na else None, ".3f")
        lines.append(f"| {r['views']} | {r['seen_fraction']:.0%} | {r['seen_only_chamfer']:.3f} / "
                     f"{r['seen_only_chamfer_squared']:.3f} | {r['seen_only_completeness_unseen']:.3f} | "
                     f"{r['resampled_chamfer']:.3f} / {r['resampled_chamfer_squared']:.4f} | {target} |")
    return "\n".join(lines) + "\n"


def shaded_mesh(mesh_path: Path, K, c2w, height: int, width: int) -> np.ndarray:
    """Headlight (|n . d|) shading of a mesh's first hits from one camera, black where it misses."""
    import trimesh

    from frugal_jax import cameras

    img = np.zeros((height, width, 3))
    if not mesh_path.is_file():
        return img
    mesh = trimesh.load(mesh_path, force="mesh")
    o, d = cameras.pixel_rays(K, c2w, cameras.pixel_centers(height, width))
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    tri, ray, _ = mesh.ray.intersects_id(o, d, multiple_hits=False, return_locations=True)
    shade = np.abs(np.sum(mesh.face_normals[tri] * d[ray], axis=-1))
    img.reshape(-1, 3)[ray] = (0.15 + 0.85 * shade)[:, None]
    return img


def figures(root: Path, results: dict, conditions: list, size: int) -> None:
    """Mesh renders per condition and measured vs predicted transients of the first condition."""
    from frugal_jax import runs
    from frugal_jax.data import resolve_data

    scene = resolve_data("transient", views=conditions[0][0], width=size, height=size)
    v = int(scene.test_ids[0])
    K, c2w = scene.intrinsics[v], scene.c2w[v]
    rows, titles = [], ["GT (integrated)"] + list(METHODS)
    gt_img = np.clip(scene.images[v] / scene.images[scene.train_ids].max(), 0, 1) ** (1 / 2.2)
    for c in conditions:
        rows.append([gt_img] + [shaded_mesh(run_dir(root, *c, m) / "mesh.ply", K, c2w, size, size) for m in METHODS])
    labels = [f"{views} views, {'clean' if not photons else f'{photons:g} ppp'}" for views, photons in conditions]
    plot_image_grid(rows, titles, root / "mesh_renders.png", row_labels=labels)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gt = np.asarray(scene.meta["transients"][v]).sum(-1)
    pixels = np.argsort(gt.sum(-1).reshape(-1))[::-1][:3]
    path = scene.meta["t0"] + scene.meta["bin_width"] * np.arange(gt.shape[-1])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.2))
    for ax, f in zip(axes, pixels):
        y, x = np.unravel_index(f, gt.shape[:2])
        ax.plot(path, gt[y, x], color="k", label="measured (clean)")
        for m in METHODS:
            out = run_dir(root, *conditions[0], m)
            if (out / "metrics.json").is_file():
                run, _ = runs.open_run(out)
                ax.plot(path, run.render_view(v)["transient"][y, x].sum(-1), label=m, linewidth=1)
        ax.set_title(f"{condition(*conditions[0])}, test pixel ({y}, {x})")
        ax.set_xlabel("path length 2r (m)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(root / "transients.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="experiments/results/transient")
    p.add_argument("--views", type=int, nargs="+", default=list(VIEWS))
    p.add_argument("--photons", type=float, nargs="+", default=list(PHOTONS), help="0 for clean")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--size", type=int, default=32, help="image width and height")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for every run")
    p.add_argument("--tabulate-only", action="store_true", help="train nothing: tabulate the finished runs")
    args = p.parse_args(argv)
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    conditions = [(v, ph) for v in args.views for ph in args.photons]
    results = {}
    for c in conditions:
        for m in args.methods:
            results[(*c, m)] = run_one(root, *c, m, args)
    rows = [{"views": c[0], "photons": c[1], "method": m,
             **{k: r.get(k) for k in ("chamfer", "chamfer_squared", "seen_fraction", "completeness_seen",
                                      "completeness_unseen", "psnr", "ssim", "depth_l1", "transient_iou",
                                      "train_seconds", "flops_per_pixel", "mesh_faces")}} for (*c, m), r in results.items()]
    write_csv(rows, root / "bench_transient.csv")
    command = " ".join(a for a in (argv or sys.argv[1:]) if a != "--tabulate-only")
    header = (f"Built-in transient scene, {args.size}x{args.size}, {args.steps} steps per run (preset fast), "
              f"command: `python experiments/bench_transient.py {command}`"
              + (" (tabulated from the finished runs; - marks a run not made)" if args.tabulate_only else "") + "\n\n")
    refs = references(args.views, args.size)
    write_csv(refs, root / "bench_transient_references.csv")
    (root / "bench_transient.md").write_text(header + metric_tables(results, conditions) + "\n"
                                             + reference_table(refs, results, conditions))
    figures(root, results, conditions, args.size)
    print((root / "bench_transient.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
