"""Pictures of model internals: WavePlanes' coefficient planes per level and orientation."""

from __future__ import annotations

from pathlib import Path

import numpy as np

AXIS_NAMES = "xyzt"


def coefficient_tiles(field) -> tuple[list[str], list[str], list[list[np.ndarray]]]:
    """Mean |coefficient| over features of every band of every plane.

    Returns:
        row labels (planes, e.g. "xt"), column labels ("A", then "H2", "V2", "D2", ..., "D1"), and
        rows of (h, w) arrays (the true coefficients, level scales applied).
    """
    rows, tiles = [], []
    for i, ab in enumerate(field.axes):
        rows.append("".join(AXIS_NAMES[a] for a in ab))
        coeffs = field.coefficients(i)
        tiles.append([np.abs(np.asarray(coeffs[0])).mean(0)]
                     + [np.abs(np.asarray(c)).mean(0) for detail in coeffs[1:] for c in detail])
    n = len(field.scales) - 1
    cols = ["A"] + [f"{o}{n - j}" for j in range(n) for o in "HVD"]
    return rows, cols, tiles


def plot_coefficients(field, path: str | Path, title: str | None = None) -> Path:
    """PNG grid of |coefficients|: one row per plane, one column per band (WavePlanes supplement Fig. 4).

    Each tile is shown with its own colour range (log scale would hide the zeros the
    compression removes); space-time rows show the coefficients of (plane - 1).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, cols, tiles = coefficient_tiles(field)
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(1.3 * len(cols), 1.3 * len(rows)), squeeze=False)
    for r, (label, row) in enumerate(zip(rows, tiles)):
        for c, tile in enumerate(row):
            ax = axes[r][c]
            ax.imshow(tile, cmap="magma", interpolation="nearest", aspect="auto")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(cols[c], fontsize=8)
            if c == 0:
                ax.set_ylabel(label + (" (t-1)" if "t" in label else ""), fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


__all__ = ["coefficient_tiles", "plot_coefficients"]
