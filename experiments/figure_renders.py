"""Side-by-side figure of a run's test renders: ground truth, render, absolute error, depth.

Usage: .venv/bin/python experiments/figure_renders.py RUN [--views 4] [--out FILE.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from frugal_jax.data import resolve_data  # noqa: E402
from frugal_jax.io import read_exr, read_json, read_png  # noqa: E402
from frugal_jax.metrics import psnr  # noqa: E402


def load_views(run: Path, n: int):
    """(view id, GT image, render, depth) for the first n test views of a run."""
    config = read_json(run / "config.json")
    scene = resolve_data(config["data"], **config["data_args"])
    out = []
    for v in scene.test_ids[:n]:
        v = int(v)
        out.append((v, scene.images[v], read_png(run / "renders" / f"test_{v:03d}.png"),
                    read_exr(run / "depth" / f"test_{v:03d}.exr")))
    return out


def draw(views, path: Path) -> None:
    """One column per view; rows: ground truth, render (with PSNR), |error| x 4, depth."""
    fig, axes = plt.subplots(4, len(views), figsize=(2.2 * len(views), 8.8), squeeze=False)
    for col, (v, gt, pred, depth) in enumerate(views):
        panels = [(gt, f"GT view {v}"), (pred, f"render {float(psnr(pred, gt)):.2f} dB"),
                  (np.clip(4 * np.abs(pred - gt), 0, 1), "|error| x 4"), (depth, "depth")]
        for row, (img, title) in enumerate(panels):
            ax = axes[row, col]
            ax.imshow(img, cmap="viridis" if img.ndim == 2 else None, interpolation="nearest")
            ax.set_title(title, fontsize=8)
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--views", type=int, default=4)
    parser.add_argument("--out", type=Path, default=Path("experiments/results/demo_renders.png"))
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    draw(load_views(args.run, args.views), args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
