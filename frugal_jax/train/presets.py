"""Presets: a method's paper settings, or settings sized for short CPU runs, then the user's overrides."""

from __future__ import annotations

import dataclasses

from ..data.scene import Scene


def with_preset(base, cls, scene: Scene, preset: str, overrides: dict):
    """``base`` with ``cls.fast_settings(scene, steps)`` applied for ``preset="fast"`` (kept for "paper"), then
    ``overrides``."""
    if preset == "fast":
        base = dataclasses.replace(base, **cls.fast_settings(scene, base.steps))
    elif preset != "paper":
        raise ValueError(f"unknown preset {preset!r}; use 'paper' or 'fast'")
    return dataclasses.replace(base, **overrides)


def fast_preset(scene: Scene, steps: int) -> dict:
    """Settings for short CPU runs: the grid sized to the images, early and repeated alpha masks.

    The final grid has ~1.25 voxels per image pixel across the box (TensoRF's 300^3 is
    sized for 800-pixel images), starts at 32^3, grows at 10/20/30 % of the run;
    the alpha mask prunes at 20 % and 40 % of the run but not before step 50, when the
    density has formed, with threshold 1e-3 (TensoRF: 1e-4 at 2000 and 4000 of 30000
    steps); samples every voxel (step_ratio 1) on 2048-ray batches.
    """
    side = int(round(1.25 * max(scene.width, scene.height)))
    at = lambda *fractions, first=1: tuple(max(first, int(round(f * steps))) for f in fractions)
    return {"n_voxel_init": min(32 ** 3, side ** 3), "n_voxel_final": side ** 3, "upsample_steps": at(0.1, 0.2, 0.3),
            "alpha_mask_steps": tuple(sorted(set(at(0.2, 0.4, first=50)))), "alpha_mask_threshold": 1e-3,
            "step_ratio": 1.0, "batch_rays": 2048}
