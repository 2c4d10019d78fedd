"""Helpers shared by the benchmark scripts: PSNR-against-seconds panels, image grids and CSV tables."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from frugal_jax.io import read_curve


def write_csv(rows: list[dict], path: Path) -> None:
    """Rows (dicts with the same keys) as a CSV file with a header."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def plot_psnr_panels(panels: dict, path: Path) -> None:
    """One panel per title: test PSNR against training seconds for each (label, run folder).

    Each run's periodic test PSNR from ``curve.csv`` (first 3 test views) is a line with dots; its
    final PSNR on all test views from ``metrics.json`` a star.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(panels), figsize=(4.7 * len(panels), 3.6), squeeze=False)
    for ax, (title, runs) in zip(axes[0], panels.items()):
        for label, run in runs:
            curve = read_curve(Path(run) / "curve.csv")
            pts = [(t, p) for t, p in zip(curve["seconds"], curve["test_psnr"]) if np.isfinite(p)]
            final = json.loads((Path(run) / "metrics.json").read_text())
            line = ax.plot(*zip(*pts), marker="o", label=label)[0] if pts else None
            ax.plot(final["train_seconds"], final["psnr"], marker="*", markersize=11, linestyle="none",
                    color=None if line is None else line.get_color())
        ax.set_title(title)
        ax.set_xlabel("training seconds (2 CPU cores)")
        ax.set_ylabel("test PSNR (dB): o first 3 test views, * all")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_image_grid(rows, titles, path: Path, panel_size=(2.1, 2.2), row_labels=None) -> None:
    """Rows of RGB images (clipped to [0, 1], alpha dropped) as one figure, titles over the first row
    and ``row_labels`` (one per row) left of the first column."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n_rows, n_cols = len(rows), len(titles)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(panel_size[0] * n_cols, panel_size[1] * n_rows), squeeze=False)
    for i, panels in enumerate(rows):
        for j, (ax, img) in enumerate(zip(axes[i], panels)):
            ax.imshow(np.clip(np.asarray(img)[..., :3], 0, 1))
            ax.axis("off")
            if i == 0:
                ax.set_title(titles[j], fontsize=9)
        if row_labels is not None:
            axes[i][0].text(-0.06, 0.5, row_labels[i], transform=axes[i][0].transAxes, rotation=90,
                            ha="right", va="center", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
