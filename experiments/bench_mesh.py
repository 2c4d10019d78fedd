"""Mesh benchmark: NeRF2Mesh on the built-in object scene, and ``export-mesh`` on a TensoRF run.

NeRF2Mesh is trained with ``frugal-jax train nerf2mesh`` (its own process); when training ends
the run extracts its mesh (marching cubes, cleaning, decimation, visibility culling), refines it
(vertex offsets + appearance, error-driven subdivision), bakes diffuse and specular-feature
textures and builds levels of detail. TensoRF is trained the same way and meshed afterwards
with ``frugal-jax export-mesh``. Finished runs are skipped, so the script resumes.

NeRF2Mesh is trained once per ``--seeds`` (default 0 1 2): its stage-1 field lands in a
worse basin for some seeds (3 dB lower on this VM for seed 0, which gave 30.28 dB on an
earlier machine with the same code). ``<out>/seeds.md`` / ``.csv`` gives every seed and the
median; the stage, LOD and render outputs come from the seed of median volume PSNR.

Writes ``<out>/bench_mesh.md`` / ``.csv`` (volume PSNR, mesh PSNR after each stage, faces,
vertices, Chamfer distance to the GT mesh, seconds per stage), ``<out>/seeds.md`` / ``.csv``,
``<out>/lod.md`` and ``<out>/mesh_renders.png`` (ground truth, volume render, baked mesh,
relit diffuse texture).

    python experiments/bench_mesh.py               # about 20 minutes on 2 cores
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from benchlib import plot_image_grid, write_csv

WIDTH = HEIGHT = 64


def train(root: Path, method: str, steps: int, seed: int = 0) -> Path:
    """The finished run of ``method`` with ``seed`` (trained now unless its metrics.json exists)."""
    out = root / "runs" / (f"object-{method}" if seed == 0 else f"object-{method}-seed{seed}")
    if not (out / "metrics.json").is_file():
        cmd = [sys.executable, "-m", "frugal_jax.cli", "train", method, "--data", "object", "--width", str(WIDTH),
               "--height", str(HEIGHT), "--steps", str(steps), "--preset", "fast", "--seed", str(seed), "--out",
               str(out), "--overwrite", "--eval-every", str(max(steps // 4, 1)), "--no-progress"]
        print("==", " ".join(cmd[3:]), flush=True)
        subprocess.run(cmd, check=True)
    return out


def export(run: Path, resolution: int) -> dict:
    """``frugal-jax export-mesh`` on a run (in its own process); returns mesh.json."""
    if not (run / "mesh" / "mesh.json").is_file():
        cmd = [sys.executable, "-m", "frugal_jax.cli", "export-mesh", str(run), "--resolution", str(resolution),
               "--lod", "0,1,2", "--faces", "30000"]
        subprocess.run(cmd, check=True)
    return json.loads((run / "mesh" / "mesh.json").read_text())


def stage_rows(n2m: dict, tensorf: dict, tensorf_mesh: dict) -> list[dict]:
    s = n2m["mesh_seconds"]
    lod0 = tensorf_mesh["levels"][0]
    return [
        {"method": "nerf2mesh", "stage": "volume (stage 1)", "psnr": n2m["psnr"], "faces": None, "vertices": None,
         "chamfer_gt": None, "seconds": n2m["train_seconds"]},
        {"method": "nerf2mesh", "stage": "mesh extracted (neural colour)", "psnr": n2m["mesh_psnr_extracted"],
         "faces": n2m["mesh_faces_extracted"], "vertices": None, "chamfer_gt": n2m["chamfer_extracted"],
         "seconds": s["extract"]},
        {"method": "nerf2mesh", "stage": "mesh refined (neural colour)", "psnr": n2m["mesh_psnr_refined"],
         "faces": n2m["mesh_faces"], "vertices": n2m["mesh_vertices"], "chamfer_gt": n2m["chamfer_refined"],
         "seconds": s["refine"]},
        {"method": "nerf2mesh", "stage": f"mesh baked ({n2m['texture_size']}^2 textures)", "psnr": n2m["mesh_psnr_baked"],
         "faces": n2m["mesh_faces"], "vertices": n2m["mesh_vertices"], "chamfer_gt": n2m["chamfer_refined"],
         "seconds": s["bake"]},
        {"method": "tensorf", "stage": "volume", "psnr": tensorf["psnr"], "faces": None, "vertices": None,
         "chamfer_gt": None, "seconds": tensorf["train_seconds"]},
        {"method": "tensorf", "stage": "export-mesh (geometry only)", "psnr": None, "faces": lod0["faces"],
         "vertices": lod0["vertices"], "chamfer_gt": lod0["chamfer_to_gt"],
         "seconds": tensorf_mesh["seconds_marching_cubes"] + tensorf_mesh["seconds_clean_cull"]},
    ]


SEED_KEYS = ("psnr", "mesh_psnr_baked", "mesh_faces", "chamfer_refined", "train_seconds")


def seed_rows(runs: dict[int, dict]) -> list[dict]:
    """One row per seed (volume and baked PSNR, faces, Chamfer of the refined mesh, train seconds) and their
    median (``seed`` None)."""
    rows = [{"seed": seed, **{k: m[k] for k in SEED_KEYS}} for seed, m in sorted(runs.items())]
    return rows + [{"seed": None, **{k: float(np.median([r[k] for r in rows])) for k in SEED_KEYS}}]


def write_seed_table(rows: list[dict], out: Path) -> None:
    lines = ["| seed | volume PSNR (dB) | baked mesh PSNR (dB) | dPSNR vs volume | faces | Chamfer to GT | train s |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        seed = "median" if r["seed"] is None else r["seed"]
        lines.append(f"| {seed} | {r['psnr']:.2f} | {r['mesh_psnr_baked']:.2f} | "
                     f"{r['mesh_psnr_baked'] - r['psnr']:+.2f} | {r['mesh_faces']:.0f} | {r['chamfer_refined']:.4f} | "
                     f"{r['train_seconds']:.1f} |")
    (out / "seeds.md").write_text("\n".join(lines) + "\n")
    write_csv(rows, out / "seeds.csv")


def median_seed(runs: dict[int, dict]) -> int:
    """The seed whose volume PSNR is the median (the lower middle one for an even count)."""
    order = sorted(runs, key=lambda seed: runs[seed]["psnr"])
    return order[(len(order) - 1) // 2]


def _f(v, spec):
    return "-" if v is None else format(v, spec)


def write_tables(rows: list[dict], n2m: dict, out: Path) -> None:
    vol = n2m["psnr"]
    lines = ["| method | stage | PSNR (dB) | dPSNR vs volume | faces | vertices | Chamfer to GT | seconds |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = None if r["psnr"] is None or r["method"] != "nerf2mesh" else r["psnr"] - vol
        lines.append(f"| {r['method']} | {r['stage']} | {_f(r['psnr'], '.2f')} | {_f(d, '+.2f')} | "
                     f"{_f(r['faces'], 'd')} | {_f(r['vertices'], 'd')} | {_f(r['chamfer_gt'], '.4f')} | "
                     f"{_f(r['seconds'], '.1f')} |")
    (out / "bench_mesh.md").write_text("\n".join(lines) + "\n")
    write_csv(rows, out / "bench_mesh.csv")
    lod = ["| level | faces | vertices | Chamfer to level 0 | Chamfer to GT | PSNR (neural colour) |",
           "|---|---|---|---|---|---|"]
    for level in n2m["lods"]:
        lod.append(f"| {level['lod']} | {level['faces']} | {level['vertices']} | {level['chamfer_to_lod0']:.4f} | "
                   f"{level['chamfer_to_gt']:.4f} | {level['psnr']:.2f} |")
    (out / "lod.md").write_text("\n".join(lod) + "\n")


def plot_renders(run: Path, views, out: Path) -> None:
    from frugal_jax.data import resolve_data
    from frugal_jax.io import read_png

    scene = resolve_data("object", width=WIDTH, height=HEIGHT)
    rows = [(scene.images[v], read_png(run / "renders" / f"test_{v:03d}.png"),
             read_png(run / "mesh" / "renders" / f"test_{v:03d}.png"),
             read_png(run / "mesh" / "renders" / f"relit_{v:03d}.png")) for v in views]
    plot_image_grid(rows, ("ground truth", "volume render", "baked mesh", "relit diffuse texture"),
                    out / "mesh_renders.png")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="experiments/results/mesh")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="NeRF2Mesh training seeds")
    args = p.parse_args(argv)
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    n2m_runs = {seed: train(root, "nerf2mesh", args.steps, seed) for seed in args.seeds}
    tensorf_run = train(root, "tensorf", args.steps)
    by_seed = {seed: json.loads((run / "metrics.json").read_text()) for seed, run in n2m_runs.items()}
    write_seed_table(seed_rows(by_seed), root)
    middle = median_seed(by_seed)
    n2m_run, n2m = n2m_runs[middle], by_seed[middle]
    tensorf = json.loads((tensorf_run / "metrics.json").read_text())
    tensorf_mesh = export(tensorf_run, 128)
    write_tables(stage_rows(n2m, tensorf, tensorf_mesh), n2m, root)
    plot_renders(n2m_run, n2m["test_views"][:3], root)
    print((root / "seeds.md").read_text())
    print((root / "bench_mesh.md").read_text())
    print((root / "lod.md").read_text())


if __name__ == "__main__":
    main()
