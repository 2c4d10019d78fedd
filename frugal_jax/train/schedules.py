"""Schedules: learning-rate decay and TensoRF's log-linear grid growth."""

from __future__ import annotations

import numpy as np
import optax


def exponential_decay(lr: float, total_steps: int, final_ratio: float) -> optax.Schedule:
    """lr * final_ratio ** (count / total_steps) (TensoRF's per-step decay)."""
    return optax.exponential_decay(lr, transition_steps=max(total_steps, 1), decay_rate=final_ratio)


def log_linear_voxels(n_init: int, n_final: int, n_stages: int) -> list[int]:
    """Voxel counts after each of n_stages upsamplings, log-spaced from n_init to n_final (exclusive of n_init)."""
    counts = np.exp(np.linspace(np.log(n_init), np.log(n_final), n_stages + 1))
    return [int(round(c)) for c in counts[1:]]


def scale_steps(steps: tuple[int, ...], reference_total: int, total: int) -> tuple[int, ...]:
    """Rescale event steps given for a reference schedule length to another length."""
    return tuple(int(round(s * total / reference_total)) for s in steps)
