"""Compute cost from XLA's cost analysis: FLOPs and bytes per call or per pixel.

The function is jitted, lowered for the given arguments, compiled, and the
compiled executable's ``cost_analysis()`` is read. Those are XLA's counts of
the optimised program (after fusion), not a hardware measurement: a matmul
``(m, k) @ (k, n)`` counts ``2 m k n`` FLOPs, an elementwise op one FLOP per
output element, a transcendental (``exp``, ``log``...) is counted apart in
``transcendentals``. Numbers depend on the backend (CPU, GPU) they were
compiled for; report the backend with them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax

__all__ = ["cost_of", "flops_per_pixel"]


def _as_dict(analysis: Any) -> dict[str, float]:
    """Normalise ``cost_analysis()`` output: a dict (new JAX) or a list of dicts (old)."""
    if analysis is None:
        raise RuntimeError("cost_of: this backend reports no cost analysis")
    if isinstance(analysis, Mapping):
        return {str(k): float(v) for k, v in analysis.items()}
    if isinstance(analysis, Sequence):
        merged: dict[str, float] = {}
        for entry in analysis:
            for k, v in (entry or {}).items():
                merged[str(k)] = merged.get(str(k), 0.0) + float(v)
        return merged
    raise TypeError(f"cost_of: unexpected cost analysis of type {type(analysis).__name__}")


def cost_of(fn: Callable, *args, static_argnums: int | Sequence[int] = (), **kwargs) -> dict:
    """XLA's cost analysis of ``jax.jit(fn)(*args, **kwargs)``.

    Args:
        fn: the function to analyse (already jitted or not).
        *args, **kwargs: example arguments (arrays or ``jax.ShapeDtypeStruct``).
        static_argnums: positions of static arguments, passed to ``jax.jit``.

    Returns:
        dict with ``flops``, ``bytes_accessed`` and ``transcendentals``
        (floats, 0 when XLA reports none), and ``raw``: every entry XLA gave.
    """
    jitted = jax.jit(fn, static_argnums=static_argnums)
    compiled = jitted.lower(*args, **kwargs).compile()
    raw = _as_dict(compiled.cost_analysis())
    return {
        "flops": raw.get("flops", 0.0),
        "bytes_accessed": raw.get("bytes accessed", 0.0),
        "transcendentals": raw.get("transcendentals", 0.0),
        "raw": raw,
    }


def flops_per_pixel(render_fn: Callable, *args, n_pixels: int, **kwargs) -> float:
    """FLOPs per rendered pixel: ``cost_of(render_fn, *args)['flops'] / n_pixels``.

    Args:
        render_fn: function rendering ``n_pixels`` pixels (rays) per call.
        *args, **kwargs: its example arguments.
        n_pixels: how many pixels one call renders (> 0).

    Returns:
        FLOPs per pixel (transcendentals not included).
    """
    if n_pixels <= 0:
        raise ValueError(f"flops_per_pixel: n_pixels must be positive, got {n_pixels}")
    return cost_of(render_fn, *args, **kwargs)["flops"] / n_pixels
