"""Dynamic-scene benchmark: WavePlanes (HP / ZMM / ZAM, wavelet levels 2 / 3 / 4) against K-Planes.

Scenes: the built-in ``dynamic`` scene (D-NeRF format: 50 monocular "teleporting" training
frames, 20 test frames at their own times and poses) and the static ``forward`` scene
(LLFF, every 8th view tests; static fields have no space-time planes, so fusion does not
apply there). Every run is a ``frugal-jax train`` command in its own process, into
``<out>/runs/<scene>-<config>/``; finished runs are skipped, so the script resumes.

For every run: test PSNR / SSIM, training seconds, model MB raw and compressed (the run's
``compressed/field.xz``), PSNR after compression; for dynamic WavePlanes runs, the static /
dynamic split scored against the scene's exact static images and moving-object masks
(:mod:`frugal_jax.metrics.split`). For the best-PSNR dynamic WavePlanes run: PSNR and size
against the compression threshold; for the cleanest split, its picture.

Writes ``<out>/bench_dynamic.{md,csv}``, ``<out>/compression.md``, ``<out>/static_split.md``,
``<out>/psnr_vs_seconds.png``, ``<out>/static_split.png`` and ``<out>/coefficients.png``.

    python experiments/bench_dynamic.py              # every configuration (about an hour on 2 cores)
    python experiments/bench_dynamic.py --only hp kplanes
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from benchlib import plot_image_grid, plot_psnr_panels, write_csv

#: configuration -> (method, overrides, scenes)
CONFIGS = {
    "hp": ("waveplanes", {"fusion": "hp"}, ("dynamic", "forward")),
    "zmm": ("waveplanes", {"fusion": "zmm"}, ("dynamic",)),
    "zam": ("waveplanes", {"fusion": "zam"}, ("dynamic",)),
    "hp-L3": ("waveplanes", {"fusion": "hp", "levels": 3}, ("dynamic",)),
    "hp-L4": ("waveplanes", {"fusion": "hp", "levels": 4}, ("dynamic",)),
    "kplanes": ("kplanes", {}, ("dynamic", "forward")),
    "hp-l1e-3": ("waveplanes", {"fusion": "hp", "time_l1": 1e-3}, ("dynamic",)),
    "hp-l1e-2": ("waveplanes", {"fusion": "hp", "time_l1": 1e-2}, ("dynamic",)),
}
SCENES = {"dynamic": (64, 64), "forward": (64, 48)}  # built-in scene -> width, height
THRESHOLDS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5)


def run_dir(root: Path, scene: str, config: str, suffix: str = "") -> Path:
    return root / "runs" / f"{scene}-{config}{suffix}"


def run_one(root: Path, scene: str, config: str, steps: int, common: dict, suffix: str = "") -> dict:
    """Train one configuration with the CLI in its own process (or read its finished metrics)."""
    out = run_dir(root, scene, config, suffix)
    if (out / "metrics.json").is_file():
        return json.loads((out / "metrics.json").read_text())
    method, extra = CONFIGS[config][:2]
    width, height = SCENES[scene]
    cmd = [sys.executable, "-m", "frugal_jax.cli", "train", method, "--data", scene, "--width", str(width),
           "--height", str(height), "--steps", str(steps), "--preset", "fast", "--out", str(out), "--overwrite",
           "--eval-every", str(max(steps // 4, 1)), "--no-progress"]
    for k, v in {**common, **extra}.items():
        cmd += ["--set", f"{k}={v}"]
    print(f"== {out.name}: {' '.join(cmd[3:])}", flush=True)
    subprocess.run(cmd, check=True)  # one process per run: compiled code never piles up
    return json.loads((out / "metrics.json").read_text())


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def table_rows(results: dict, splits: dict) -> list[dict]:
    rows = []
    for (scene, config), m in results.items():
        base = results.get((scene, "kplanes"))
        split = splits.get((scene, config), {})
        rows.append({"scene": scene, "config": config, "method": m["method"], "psnr": m["psnr"], "ssim": m["ssim"],
                     "train_s": m["train_seconds"], "mb_raw": m["model_mb_raw"],
                     "mb_compressed": m["model_mb_compressed"], "ratio": m["compression_ratio"],
                     "psnr_compressed": m["psnr_compressed"], "d_psnr_compression": m["psnr_compressed"] - m["psnr"],
                     "d_psnr_vs_kplanes": None if base is None else m["psnr"] - base["psnr"],
                     "time_x_kplanes": None if base is None else m["train_seconds"] / base["train_seconds"],
                     "flops_per_pixel": m["flops_per_pixel"], "samples_per_ray": m["samples_per_ray"],
                     "still_psnr": split.get("still_psnr"), "moving_absent": split.get("moving_absent")})
    return rows


def write_tables(rows: list[dict], out: Path) -> None:
    write_csv(rows, out / "bench_dynamic.csv")
    lines = ["| scene | config | PSNR | SSIM | train s | MB raw | MB compressed | ratio | PSNR compressed | "
             "dPSNR compr. | dPSNR vs K-Planes | time x K-Planes | MFLOPs/px | samples/ray | static split: "
             "still PSNR | moving absent |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['config']} | {r['psnr']:.2f} | {r['ssim']:.3f} | {r['train_s']:.0f} | "
                     f"{r['mb_raw']:.3f} | {r['mb_compressed']:.3f} | {r['ratio']:.2f} | {r['psnr_compressed']:.2f} | "
                     f"{r['d_psnr_compression']:+.2f} | {_fmt(r['d_psnr_vs_kplanes'], '+.2f')} | "
                     f"{_fmt(r['time_x_kplanes'], '.2f')} | {r['flops_per_pixel'] / 1e6:.2f} | "
                     f"{r['samples_per_ray']:.1f} | {_fmt(r['still_psnr'], '.2f')} | "
                     f"{_fmt(None if r['moving_absent'] is None else 100 * r['moving_absent'], '.0f')} |")
    (out / "bench_dynamic.md").write_text("\n".join(lines) + "\n")


def compression_sweep(run: Path, out: Path, thresholds=THRESHOLDS) -> list[dict]:
    """Size and test PSNR of one trained run's field compressed at each threshold."""
    from frugal_jax import runs
    from frugal_jax.io.compressed import load_compressed, save_compressed
    from frugal_jax.metrics import psnr

    trained, _ = runs.open_run(run)
    scene = trained.scene
    base = float(np.mean([psnr(trained.render_view(int(v))["rgb"], scene.images[v]) for v in scene.test_ids]))
    rows = []
    for th in thresholds:
        path = out / f"sweep_{th:g}.xz"
        stats = save_compressed(path, trained.state.params, th)
        field = load_compressed(path, trained.state.params)
        p = float(np.mean([psnr(trained.render_view(int(v), field=field)["rgb"], scene.images[v])
                           for v in scene.test_ids]))
        rows.append({"threshold": th, "kept": stats["kept_fraction"], "mb": stats["compressed_bytes"] / 2 ** 20,
                     "ratio": stats["ratio"], "psnr": p, "d_psnr": p - base})
        path.unlink()
    lines = [f"Compression of `{run.name}` (raw {stats['raw_bytes'] / 2 ** 20:.3f} MB, PSNR {base:.2f} dB)", "",
             "| threshold | coefficients kept | MB | ratio | PSNR | dPSNR |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['threshold']:g} | {r['kept']:.3f} | {r['mb']:.3f} | {r['ratio']:.2f} | {r['psnr']:.2f} | "
              f"{r['d_psnr']:+.2f} |" for r in rows]
    (out / "compression.md").write_text("\n".join(lines) + "\n")
    return rows


def open_with_exact_scene(run: Path):
    """A trained dynamic run and the exact built-in scene regenerated for it (static images and
    moving masks), checked against the run's training and test views."""
    from frugal_jax import runs
    from frugal_jax.data.synthetic.dynamic import make_dynamic_scene

    trained, _ = runs.open_run(run)
    scene = trained.scene
    w, h = SCENES["dynamic"]
    exact = make_dynamic_scene(width=w, height=h, views=len(scene.train_ids), test_views=len(scene.test_ids))
    views = np.concatenate([scene.train_ids, scene.test_ids])
    if not np.allclose(exact.images[views], scene.images[views], atol=1.5 / 255):
        raise RuntimeError(f"{run}: the regenerated scene does not match the trained one's views")
    return trained, exact


def split_scores(run: Path, out: Path | None = None, reduce: str = "identity") -> dict:
    """The static / dynamic split of a dynamic run (``reduce``: see ``PlaneRun.static_field``; the
    paper's zeroed space-time coefficients by default), scored against the exact scene (all test
    views); with ``out``, also its picture and table there."""
    from frugal_jax.metrics.split import static_split_scores

    trained, exact = open_with_exact_scene(run)
    scene = trained.scene
    still_field = trained.static_field(reduce)
    full, still = [], []
    for v in scene.test_ids:
        full.append(trained.render_view(int(v))["rgb"])
        still.append(trained.render_view(int(v), field=still_field)["rgb"])
    full, still = np.clip(np.stack(full), 0, 1), np.clip(np.stack(still), 0, 1)
    ids = scene.test_ids
    gt_static, mask = exact.meta["static_images"][ids], exact.meta["moving_mask"][ids]
    scores = static_split_scores(still, full, gt_static, exact.images[ids], mask)
    if out is None:
        return scores
    # a picture of the first test views: GT, render, static render, static GT, |full - static|
    rows = [(exact.images[ids[i]], full[i], still[i], gt_static[i], np.abs(full[i] - still[i]))
            for i in range(min(3, len(ids)))]
    plot_image_grid(rows, ("ground truth", "WavePlanes", "static part", "static ground truth", "|full - static|"),
                    out / "static_split.png", panel_size=(2.2, 2.3))
    lines = [f"Static / dynamic split of `{run.name}` on {len(ids)} test views "
             f"({100 * scores['moving_fraction']:.1f} % of pixels show a moving object)", "",
             "| measure | value |", "|---|---|",
             f"| PSNR static render vs full render, pixels with no moving object | {scores['still_psnr']:.2f} |",
             f"| PSNR static render vs exact static image, moving-object pixels | {scores['moving_psnr_static_gt']:.2f} |",
             f"| PSNR static render vs exact full image, moving-object pixels | {scores['moving_psnr_full_gt']:.2f} |",
             f"| moving-object pixels closer to the static image than to the full one | "
             f"{100 * scores['moving_absent']:.1f} % |"]
    (out / "static_split.md").write_text("\n".join(lines) + "\n")
    return scores


def plot_curves(root: Path, keys, out: Path) -> None:
    scenes = sorted({s for s, _ in keys})
    plot_psnr_panels({scene: [(c, run_dir(root, s, c)) for s, c in keys if s == scene] for scene in scenes},
                     out / "psnr_vs_seconds.png")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="experiments/results/dynamic")
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--only", nargs="*", default=None, help="restrict to these configurations")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="shared config override")
    args = p.parse_args(argv)
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    common = dict(kv.split("=", 1) for kv in args.set)
    keys = [(s, c) for c, (_, _, scenes) in CONFIGS.items() for s in scenes
            if args.only is None or c in args.only]
    results = {k: run_one(root, *k, args.steps, common) for k in keys}
    splits = {k: split_scores(run_dir(root, *k)) for k, m in results.items()
              if k[0] == "dynamic" and m["method"] == "waveplanes"}
    rows = table_rows(results, splits)
    write_tables(rows, root)
    plot_curves(root, keys, root)
    if splits:
        best = max(splits, key=lambda k: results[k]["psnr"])
        clean = max(splits, key=lambda k: splits[k]["still_psnr"] + splits[k]["moving_psnr_static_gt"])
        compression_sweep(run_dir(root, *best), root)
        split_scores(run_dir(root, *clean), root)
        shutil.copy(run_dir(root, *best) / "renders" / "coefficients.png", root / "coefficients.png")
        print((root / "compression.md").read_text())
        print((root / "static_split.md").read_text())
    print((root / "bench_dynamic.md").read_text())


if __name__ == "__main__":
    main()
