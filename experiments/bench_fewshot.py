"""Few-shot benchmark: TensoRF vs FrugalNeRF and its ablations on the built-in scenes.

Scenes: ``forward`` written as LLFF (LLFF protocol: every 8th view tests, n training
views spread over the rest), ``object`` written as DTU with 49 views (DTU protocol:
train ids 25, 22, 28, ..., 25 test ids, masked metrics) and ``sequence``, the forward scene's
first 31 views in grid order written as one RealEstate-10K sequence (protocol: frames 0, 10,
20, 30 train, the other 27 frames test; FrugalNeRF's RE10K config; ray bounds 2 to 10.5). All carry synthetic monocular
depth (GT depth through an unknown affine map plus 5 % noise) for the mono-depth
configuration. Every run is a ``frugal-jax train`` command in its own process, into
``<out>/runs/<scene>-<views>v-<config>/``; finished runs are skipped, so the script
resumes.

Depth L1 is scored against the scene's GT mesh (``gt_mesh.ply``, ray-cast per test pixel) in the loaded
scene's units: NDC runs' ray parameter t' is mapped to z = near / (1 - t') within the scene's bounds.

Writes ``<out>/bench_fewshot.{md,csv}``, ``<out>/psnr_vs_seconds.png`` (test PSNR
against training seconds for every configuration) and ``<out>/depth_<scene>.png``
(depth maps of a test view: GT, TensoRF, FrugalNeRF and FrugalNeRF's three scales).

    python experiments/bench_fewshot.py            # the full grid (hours on 2 CPU cores)
    python experiments/bench_fewshot.py --quick    # forward 2-view ablations + object 2-view
    python experiments/bench_fewshot.py --views 3 4 --scenes forward --only tensorf frugalnerf
    python experiments/bench_fewshot.py --scenes sequence --only tensorf frugalnerf
    python experiments/bench_fewshot.py --scene-seed 1 --scenes forward --views 2 \
        --only tensorf geo-w1 geo-w10 geo-w100 geo-metric --out experiments/results/fewshot_select
                                                   # the L_geo weight probes on another layout
    python experiments/bench_fewshot.py --scene-seed 1 --seed 1 --scenes forward --views 2 \
        --only tensorf scales-1-4-16 scales-1-4-8 scales-1-4 scales-1-2-4 geo-w100 \
        --out experiments/results/fewshot_scales/layout1_seed1      # the scale-factor probes
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np

from frugal_jax.data import make_scene, resolve_data, write_scene
from frugal_jax.data.synthetic import write_mono_depth
from frugal_jax.io import read_exr
from frugal_jax.losses.reprojection import ndc_t_to_z
from frugal_jax.mesh.raster import rasterize_view

from benchlib import plot_psnr_panels, write_csv

#: configuration -> (method, overrides)
CONFIGS = {
    "tensorf": ("tensorf", {}),
    "tensorf-w0": ("tensorf", {"weight_threshold": 0.0}),  # colour on every sample (black backgrounds)
    "frugalnerf": ("frugalnerf", {}),
    "geo-w1": ("frugalnerf", {"geo_weight": 1.0}),  # L_geo weight probes (NDC ray parameter or metric distance)
    "geo-w10": ("frugalnerf", {"geo_weight": 10.0}),
    "geo-w100": ("frugalnerf", {"geo_weight": 100.0}),
    "geo-metric": ("frugalnerf", {"geo_depth": "metric", "geo_weight": 0.01}),  # L_geo on world z, the code's weight
    "no-geo": ("frugalnerf", {"geo_weight": 0.0}),
    "single-scale": ("frugalnerf", {"scale_factors": (1,), "geo_weight": 0.0}),
    "bilinear": ("frugalnerf", {"downsample": "bilinear"}),
    "mono": ("frugalnerf", {"mono_weight": 0.05}),
    # the DTU config's smoothness weight (50) is for 400x300 images: at 64x48 neighbouring depths differ
    # ~6x more, their squares ~40x, so 50 / 40 is about the same pull per unit of depth gradient
    "smooth-1": ("frugalnerf", {"smooth_weight": 1.0}),
    "scales-1-4-16": ("frugalnerf", {"scale_factors": (1, 4, 16)}),  # the paper's factors (fast default: 1, 2, 4)
    "scales-1-2-4": ("frugalnerf", {"scale_factors": (1, 2, 4)}),  # scale-factor probes (layout 1)
    "scales-1-4-8": ("frugalnerf", {"scale_factors": (1, 4, 8)}),
    "scales-1-4": ("frugalnerf", {"scale_factors": (1, 4)}),
}
#: configurations run only when --only names them
ON_REQUEST = ("tensorf-w0", "geo-w1", "geo-w10", "geo-w100", "smooth-1", "scales-1-4-16", "scales-1-2-4",
              "scales-1-4-8", "scales-1-4")
#: shared CPU settings on top of --preset fast: 64 NDC samples, 1024 training rays (FrugalNeRF's fast
#: preset adds 512 unseen-pose rays and scale factors 1, 2, 4)
COMMON = {"ndc_samples": 64, "batch_rays": 1024, "eval_chunk": 4096}
#: bench scene -> (built-in scene, format, views generated, extra `frugal-jax train` arguments); RE10K
#: files record no bounds: the sequence gets the forward scene's (its LLFF bounds are 2.2 to 10.1)
SCENES = {"forward": ("forward", "llff", 24, ()), "object": ("object", "dtu", 49, ("--protocol", "dtu")),
          "sequence": ("forward", "re10k", 31, ("--bounds", "2", "10.5"))}
#: the scenes of the default grid (``sequence`` runs when --scenes names it)
DEFAULT_SCENES = ("forward", "object")


def scene_dir(root: Path, name: str, width: int, height: int, seed: int = 0) -> Path:
    """Render and write a scene (with synthetic monocular depth) once; ``seed`` draws the built-in's layout."""
    builtin, fmt, n_views, _ = SCENES[name]
    folder = root / "scenes" / (f"{name}-{fmt}-{width}x{height}" + (f"-seed{seed}" if seed else ""))
    if not (folder / "done").is_file():
        scene = make_scene(builtin, width=width, height=height, views=n_views, seed=seed)
        write_scene(scene, fmt, folder)
        write_mono_depth(scene, folder, seed=0)
        (folder / "done").write_text("ok\n")
    return folder


def run_one(root: Path, scene: str, views: int, config: str, width: int, height: int, steps: int,
            scene_seed: int = 0, seed: int = 0) -> dict:
    """Train one configuration with the CLI in its own process (or read its finished metrics)."""
    out = root / "runs" / f"{scene}-{views}v-{config}"
    if (out / "metrics.json").is_file():
        return json.loads((out / "metrics.json").read_text())
    method, extra = CONFIGS[config]
    overrides = {**COMMON, **extra}
    data = scene_dir(root, scene, width, height, scene_seed)
    cmd = [sys.executable, "-m", "frugal_jax.cli", "train", method, "--data", str(data), "--views", str(views),
           "--steps", str(steps), "--preset", "fast", "--out", str(out), "--overwrite",
           "--eval-every", str(max(steps // 4, 1)), "--seed", str(seed)]
    for k, v in overrides.items():
        cmd += ["--set", f"{k}={','.join(map(str, v)) if isinstance(v, tuple) else v}"]
    cmd += list(SCENES[scene][3])
    print(f"== {out.name}: {' '.join(cmd[2:])}", flush=True)
    subprocess.run(cmd, check=True)  # one process per run: compiled code never piles up
    return json.loads((out / "metrics.json").read_text())


def mesh_depth(scene, view: int):
    """GT depth of a view from the scene's mesh, in the units the run renders, and the hit mask.

    NDC scenes: world z (the recentred LLFF frame's forward axis, which NDC's ray parameter t' measures
    as ``t' = 1 - near / z``); others: distance along the unit pixel ray. None without a mesh.
    """
    mesh = scene.meta.get("mesh")
    if mesh is None:
        return None
    r = rasterize_view(np.asarray(mesh.vertices), np.asarray(mesh.faces), scene.intrinsics[view], scene.c2w[view],
                       scene.height, scene.width)
    hit = (r.tri_id >= 0).reshape(scene.height, scene.width)
    points = np.asarray(r.points, np.float64).reshape(scene.height, scene.width, 3)
    if scene.ndc:
        return points[..., 2], hit
    return np.linalg.norm(points - scene.c2w[view][:3, 3], axis=-1), hit


def rendered_depth(scene, depth: np.ndarray) -> np.ndarray:
    """A run's depth render in :func:`mesh_depth`'s units: NDC t' becomes z = near / (1 - t'), clipped
    to the scene's depth bounds (t' near 1 is infinitely far)."""
    if not scene.ndc:
        return depth
    z = np.asarray(ndc_t_to_z(depth, scene.meta["ndc_near"]), np.float64)
    return np.clip(z, scene.meta["bounds"].min(), scene.meta["bounds"].max())


def run_scene(run_dir: Path):
    """The scene a run trained on, loaded as its ``config.json`` records it."""
    return _scene_and_depths(_data_of(run_dir))[0]


def _data_of(run_dir: Path) -> str:
    """The data a run's ``config.json`` records (source and loader arguments), as a key for
    :func:`_scene_and_depths`."""
    saved = json.loads((run_dir / "config.json").read_text())
    return json.dumps([saved["data"], saved["data_args"]], sort_keys=True)


@functools.lru_cache(maxsize=4)
def _scene_and_depths(data: str):
    """The scene of :func:`_data_of`'s key and :func:`mesh_depth` of its test views, made once for all the runs
    that share the scene (rasterising the GT mesh takes longer than reading a run's depth)."""
    source, args = json.loads(data)
    scene = resolve_data(source, **args)
    return scene, [mesh_depth(scene, int(v)) for v in scene.test_ids]


def depth_error(run_dir: Path):
    """Mean over the test views of the L1 depth error on pixels that hit the GT mesh (and lie in the
    object mask where the scene has masks), in the loaded scene's units; None without a GT mesh."""
    scene, depths = _scene_and_depths(_data_of(run_dir))
    errors = []
    for v, gt in zip(scene.test_ids, depths):
        if gt is None:
            return None
        z, mask = gt
        if scene.masks is not None:
            mask = mask & (scene.masks[v] > 0.5)  # not in place: the cached mask stays
        pred = rendered_depth(scene, read_exr(run_dir / "depth" / f"test_{int(v):03d}.exr"))
        errors.append(float(np.mean(np.abs(pred - z)[mask])))
    return float(np.mean(errors))


def table_rows(results: dict, depth_l1: dict | None = None) -> list[dict]:
    """Table rows; ``depth_l1`` maps a result key to its :func:`depth_error` (else metrics.json's)."""
    rows = []
    for (scene, views, config), m in results.items():
        base = results.get((scene, views, "tensorf"))
        rows.append({"scene": scene, "views": views, "config": config, "psnr": m["psnr"],
                     "masked_psnr": m.get("masked_psnr"), "ssim": m["ssim"], "lpips": m.get("lpips"),
                     "depth_l1": (depth_l1 or {}).get((scene, views, config), m.get("depth_l1")),
                     "train_s": m["train_seconds"],
                     "flops_per_pixel": m["flops_per_pixel"], "samples_per_ray": m["samples_per_ray"],
                     "d_psnr_vs_tensorf": None if base is None else m["psnr"] - base["psnr"],
                     "time_ratio_vs_tensorf": None if base is None else m["train_seconds"] / base["train_seconds"]})
    return rows


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def write_tables(rows: list[dict], out: Path) -> None:
    write_csv(rows, out / "bench_fewshot.csv")
    lines = ["| scene | views | config | PSNR | masked PSNR | SSIM | LPIPS | depth L1 | train s | "
             "dPSNR vs TensoRF | time x TensoRF | MFLOPs/px | samples/ray |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['views']} | {r['config']} | {r['psnr']:.2f} | {_fmt(r['masked_psnr'], '.2f')} "
                     f"| {r['ssim']:.3f} | {_fmt(r['lpips'], '.3f')} | {_fmt(r['depth_l1'], '.4f')} | "
                     f"{r['train_s']:.0f} | {_fmt(r['d_psnr_vs_tensorf'], '+.2f')} | "
                     f"{_fmt(r['time_ratio_vs_tensorf'], '.2f')} | {r['flops_per_pixel'] / 1e6:.2f} | "
                     f"{r['samples_per_ray']:.1f} |")
    (out / "bench_fewshot.md").write_text("\n".join(lines) + "\n")


def plot_curves(root: Path, keys, out: Path) -> None:
    groups = sorted({(s, v) for s, v, _ in keys})
    plot_psnr_panels({f"{scene}, {views} views": [(c, root / "runs" / f"{s}-{v}v-{c}") for s, v, c in keys
                                                   if (s, v) == (scene, views)] for scene, views in groups},
                     out / "psnr_vs_seconds.png")


def plot_depths(root: Path, scene: str, views: int, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    frugal = root / "runs" / f"{scene}-{views}v-frugalnerf"
    tensorf = root / "runs" / f"{scene}-{views}v-tensorf"
    if not ((frugal / "metrics.json").is_file() and (tensorf / "metrics.json").is_file()):
        return
    v = json.loads((frugal / "metrics.json").read_text())["test_views"][0]
    data = run_scene(frugal)
    panels = [("TensoRF", read_exr(tensorf / "depth" / f"test_{v:03d}.exr")),
              ("FrugalNeRF", read_exr(frugal / "depth" / f"test_{v:03d}.exr"))]
    factors = json.loads((frugal / "config.json").read_text())["config"]["scale_factors"]
    panels += [(f"FrugalNeRF x{f}", read_exr(frugal / "depth" / f"test_{v:03d}_x{f}.exr")) for f in factors]
    panels = [(title, rendered_depth(data, d)) for title, d in panels]
    gt = mesh_depth(data, v)
    if gt is not None:
        panels.insert(0, ("GT (mesh)", np.where(gt[1], gt[0], np.nan)))
    lo = min(float(np.nanpercentile(d, 1)) for _, d in panels)
    hi = max(float(np.nanpercentile(d, 99)) for _, d in panels)
    fig, axes = plt.subplots(1, len(panels), figsize=(3 * len(panels), 2.6))
    for ax, (title, d) in zip(axes, panels):
        ax.imshow(d, cmap="turbo", vmin=lo, vmax=hi)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    unit = "z, NDC t' mapped to z" if data.ndc else "ray distance"
    fig.suptitle(f"{scene}, {views} views, test view {v}: depth ({unit}, scene units)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / f"depth_{scene}.png", dpi=120)
    plt.close(fig)


def plan(quick: bool, views_list, scenes=DEFAULT_SCENES, only=None) -> list[tuple[str, int, str]]:
    configs = [c for c in CONFIGS if c not in ON_REQUEST] if only is None else [c for c in CONFIGS if c in only]
    if quick:
        return [("forward", 2, c) for c in configs] + [("object", 2, c) for c in ("tensorf", "frugalnerf")
                                                      if only is None or c in only]
    return [(s, v, c) for s in scenes for v in views_list for c in configs]


def finished_runs(root: Path) -> list[tuple[str, int, str]]:
    """(scene, views, config) of every run under ``root/runs`` with its metrics, in plan order."""
    scenes, configs = list(SCENES), list(CONFIGS)
    keys = []
    for path in (root / "runs").glob("*/metrics.json"):
        scene, views, config = path.parent.name.split("-", 2)
        if scene in SCENES and config in CONFIGS and views.endswith("v") and views[:-1].isdigit():
            keys.append((scene, int(views[:-1]), config))
    return sorted(keys, key=lambda k: (scenes.index(k[0]), k[1], configs.index(k[2])))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="experiments/results/fewshot")
    p.add_argument("--quick", action="store_true", help="forward 2-view ablations and object 2-view only")
    p.add_argument("--views", type=int, nargs="+", default=[2, 3, 4])
    p.add_argument("--scenes", nargs="+", default=list(DEFAULT_SCENES), choices=list(SCENES))
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--height", type=int, default=48)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--seed", type=int, default=0, help="initialisation and ray-sampling seed of every run")
    p.add_argument("--scene-seed", type=int, default=0, help="layout of the built-in scenes (1: the layout the "
                   "L_geo weight was chosen on)")
    p.add_argument("--only", nargs="*", default=None, help="restrict to these configurations (and run those "
                   f"of {ON_REQUEST})")
    p.add_argument("--tabulate-only", action="store_true", help="train nothing: tables and plots of every "
                   "finished run under --out")
    args = p.parse_args(argv)
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    if args.tabulate_only:
        keys = finished_runs(root)
        if not keys:
            raise SystemExit(f"{root / 'runs'}: no finished runs to tabulate")
    else:
        keys = plan(args.quick, args.views, args.scenes, args.only)
    results = {k: run_one(root, *k, args.width, args.height, args.steps, args.scene_seed, args.seed) for k in keys}
    rows = table_rows(results, {k: depth_error(root / "runs" / f"{k[0]}-{k[1]}v-{k[2]}") for k in keys})
    write_tables(rows, root)
    plot_curves(root, keys, root)
    for scene in SCENES:
        plot_depths(root, scene, 2, root)
    gains = [r["d_psnr_vs_tensorf"] for r in rows if r["config"] == "frugalnerf" and r["d_psnr_vs_tensorf"] is not None]
    if gains:
        print(f"FrugalNeRF - TensoRF: median {statistics.median(gains):+.2f} dB over {len(gains)} settings")
    print((root / "bench_fewshot.md").read_text())


if __name__ == "__main__":
    main()
