"""2-D discrete wavelet transforms in JAX, mode "periodization", equal to PyWavelets'.

Forward (``dwt2``, ``wavedec2``) and inverse (``idwt2``, ``waverec2``) transforms act on
the last two axes of an array; leading axes are batched, e.g. ``(C, H, W)`` feature
planes. They are linear maps written as matrix products with small precomputed
(static-shape) matrices, so they are exact, differentiable and jittable; the wavelet
name and the level are static (Python values), never traced.

Filter banks are PyWavelets' own (``pywt.Wavelet(name).filter_bank``), stored in
``wavelet_filters.json`` next to this module by ``experiments/make_wavelet_filters.py``;
PyWavelets is not needed at run time. Stored: haar, db1..db20, sym2..sym20,
coif1..coif17, bior* and rbio* (see ``wavelist()``).

Periodization, as PyWavelets defines it, along one axis of length ``n`` with a filter
``f`` of even length ``F`` (PyWavelets zero-pads the biorthogonal filters to even
length): a signal of odd length is first extended by repeating its last sample, giving
length ``N = n + n % 2``; then, with indices taken modulo ``N``,

    approx[o] = sum_j dec_lo[j] * x[(F // 2 + 2 o - j) mod N],   o = 0 .. N/2 - 1

(``dec_hi`` for the detail), so a level has ``ceil(n / 2)`` coefficients, even when the
filter is longer than the signal (it then wraps around several times). The inverse of
``m`` approximation and ``m`` detail coefficients has length ``2 m``:

    x[(2 o + j - (F // 2 - 1)) mod 2m] += rec_lo[j] * approx[o] + rec_hi[j] * detail[o].

Odd sizes, as in PyWavelets: ``waverec2`` of a decomposition of an ``(H, W)`` plane
returns ``(H + H % 2, W + W % 2)``, the plane extended by its repeated last row / column;
crop with ``[..., :H, :W]`` to get the input back. Going up the levels, ``waverec2`` drops
the last row / column of an approximation that is one larger than the next level's
details (``pywt.waverec2`` does the same).

For orthogonal wavelets (haar, db, sym, coif) the analysis matrix is orthogonal on even
sizes, so ``idwt2`` is the transpose (adjoint) of ``dwt2``; for ``biorX.Y`` the adjoint of
the analysis is the synthesis of ``rbioX.Y``.
"""

from __future__ import annotations

import functools
import json
import operator
import warnings
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = [
    "MODE",
    "wavelist",
    "filter_bank",
    "is_orthogonal",
    "max_level",
    "dwt2",
    "idwt2",
    "wavedec2",
    "waverec2",
]

MODE = "periodization"
_FILTERS_PATH = Path(__file__).with_name("wavelet_filters.json")
_HIGHEST = jax.lax.Precision.HIGHEST  # no TF32 / bf16 passes on accelerators



# ----------------------------------------------------------------------------- filters


@functools.lru_cache(maxsize=1)
def _table() -> dict:
    with open(_FILTERS_PATH) as fh:
        return json.load(fh)["wavelets"]


def wavelist(family: str | None = None) -> list[str]:
    """Names of the stored wavelets, optionally of one family ("haar", "db", "sym", "coif", "bior", "rbio")."""
    names = list(_table())
    if family is None:
        return names
    return [n for n in names if n.rstrip("0123456789.") == family]


def _check_name(wavelet) -> str:
    if not isinstance(wavelet, str):
        raise ValueError(f"wavelet must be a wavelet name (str), got {type(wavelet).__name__}: {wavelet!r}")
    if wavelet not in _table():
        raise ValueError(
            f"unknown wavelet {wavelet!r}: frugal_jax.wavelets has haar, db1..db20, sym2..sym20, "
            f"coif1..coif17, bior1.1..bior6.8 and rbio1.1..rbio6.8 (full list: wavelist())"
        )
    return wavelet


@functools.lru_cache(maxsize=None)
def _bank(wavelet: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    entry = _table()[_check_name(wavelet)]
    out = tuple(np.asarray(entry[k], dtype=np.float64) for k in ("dec_lo", "dec_hi", "rec_lo", "rec_hi"))
    for a in out:
        a.setflags(write=False)
    return out


def filter_bank(wavelet: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The filter bank ``(dec_lo, dec_hi, rec_lo, rec_hi)`` (float64 NumPy), equal to ``pywt.Wavelet(wavelet).filter_bank``."""
    return tuple(a.copy() for a in _bank(wavelet))


def is_orthogonal(wavelet: str) -> bool:
    """PyWavelets' ``Wavelet(wavelet).orthogonal`` flag."""
    return bool(_table()[_check_name(wavelet)]["orthogonal"])


# ------------------------------------------------------------------------------ levels


def _filter_len(wavelet: str) -> int:
    return len(_bank(wavelet)[0])


def _axis_max_level(n: int, filter_len: int) -> int:
    """``pywt.dwt_max_level(n, filter_len)``: the largest L with (filter_len - 1) * 2**L <= n (0 if none)."""
    if n < filter_len - 1:
        return 0
    level = 0
    while (filter_len - 1) << (level + 1) <= n:
        level += 1
    return level


def max_level(shape: int | Sequence[int], wavelet: str) -> int:
    """The deepest level without boundary effects, like ``pywt.dwt_max_level`` / ``pywt.dwtn_max_level``.

    Args:
        shape: an axis length (1-D), or an array shape whose last two axes are the plane.
        wavelet: wavelet name.

    Returns:
        ``min`` over the plane's axes of ``floor(log2(n / (dec_len - 1)))``, or 0.
    """
    filter_len = _filter_len(_check_name(wavelet))
    sizes = (shape,) if isinstance(shape, (int, np.integer)) else tuple(shape)[-2:]
    if not sizes:
        raise ValueError(f"max_level needs an axis length or a non-empty shape, got {shape!r}")
    sizes = tuple(_check_size(s, "shape") for s in sizes)
    return min(_axis_max_level(s, filter_len) for s in sizes)


def _check_size(n, what: str) -> int:
    try:
        n = operator.index(n)
    except TypeError:
        raise ValueError(f"{what} must hold integers, got {n!r}") from None
    if n < 1:
        raise ValueError(f"{what} must hold positive lengths, got {n}")
    return n


def _check_level(level, shape: tuple[int, int], wavelet: str) -> int:
    top = max_level(shape, wavelet)
    if level is None:
        return top
    if isinstance(level, bool):
        raise ValueError(f"level must be an integer >= 0 or None, got {level!r}")
    try:
        level = operator.index(level)
    except TypeError:
        raise ValueError(f"level must be an integer >= 0 or None, got {level!r}") from None
    if level < 0:
        raise ValueError(f"level must be >= 0, got {level}")
    if level > top:
        warnings.warn(
            f"wavedec2: level {level} is above max_level {top} for a {shape[0]}x{shape[1]} plane and "
            f"{wavelet!r}: all coefficients will experience boundary effects (as pywt warns)",
            stacklevel=3,
        )
    return level


def _check_mode(mode: str) -> None:
    if mode != MODE:
        raise ValueError(f"only mode={MODE!r} is implemented, got mode={mode!r}")


# ---------------------------------------------------------------------------- matrices


@functools.lru_cache(maxsize=None)
def _analysis_matrix(wavelet: str, n: int) -> np.ndarray:
    """(2 m, n) float64, m = ceil(n / 2): rows 0..m-1 give the approximation, rows m..2m-1 the detail."""
    dec_lo, dec_hi, _, _ = _bank(wavelet)
    f = len(dec_lo)
    n_ext = n + n % 2
    m = n_ext // 2
    o = np.arange(m)[:, None]
    j = np.arange(f)[None, :]
    cols = (f // 2 + 2 * o - j) % n_ext
    cols = np.minimum(cols, n - 1)  # the odd-length extension repeats the last sample
    rows = np.broadcast_to(o, cols.shape)
    mat = np.zeros((2 * m, n))
    np.add.at(mat, (rows, cols), np.broadcast_to(dec_lo[None, :], cols.shape))
    np.add.at(mat, (rows + m, cols), np.broadcast_to(dec_hi[None, :], cols.shape))
    mat.setflags(write=False)
    return mat


@functools.lru_cache(maxsize=None)
def _synthesis_matrix(wavelet: str, m: int) -> np.ndarray:
    """(2 m, 2 m) float64: signal = matrix @ concat(approximation, detail), each of length m."""
    _, _, rec_lo, rec_hi = _bank(wavelet)
    f = len(rec_lo)
    n = 2 * m
    o = np.arange(m)[None, :]
    j = np.arange(f)[:, None]
    rows = (2 * o + j - (f // 2 - 1)) % n
    cols = np.broadcast_to(o, rows.shape)
    mat = np.zeros((n, n))
    np.add.at(mat, (rows, cols), np.broadcast_to(rec_lo[:, None], rows.shape))
    np.add.at(mat, (rows, cols + m), np.broadcast_to(rec_hi[:, None], rows.shape))
    mat.setflags(write=False)
    return mat


# ------------------------------------------------------------------------ transforms


def _float_dtype(dtype) -> jnp.dtype:
    if jnp.issubdtype(dtype, jnp.complexfloating):
        raise ValueError(f"complex input is not supported (got dtype {dtype})")
    if jnp.issubdtype(dtype, jnp.floating):
        return jnp.promote_types(dtype, jnp.float32)  # float16 / bfloat16 -> float32; float64 kept
    return jnp.dtype(jnp.float32)


def _as_plane_array(x, what: str) -> jax.Array:
    x = jnp.asarray(x)
    if x.ndim < 2:
        raise ValueError(f"{what} must have at least 2 axes (..., H, W), got shape {x.shape}")
    for n in x.shape[-2:]:
        if n < 1:
            raise ValueError(f"{what} must have non-empty plane axes, got shape {x.shape}")
    return x.astype(_float_dtype(x.dtype))


def dwt2(
    x: Float[Array, "*batch H W"], wavelet: str, mode: str = MODE
) -> tuple[Float[Array, "*batch h w"], tuple[Float[Array, "*batch h w"], ...]]:
    """Single-level 2-D DWT over the last two axes, equal to ``pywt.dwt2(x, wavelet, mode='periodization')``.

    Args:
        x: (..., H, W) array; float32 unless it is float64 (with x64 enabled).
        wavelet: wavelet name (static).
        mode: must be "periodization".

    Returns:
        ``(cA, (cH, cV, cD))``, each (..., ceil(H/2), ceil(W/2)). cH is high-pass along
        axis -2 (rows) and low-pass along axis -1, cV the reverse, cD high-pass along both.
    """
    _check_mode(mode)
    wavelet = _check_name(wavelet)
    x = _as_plane_array(x, "dwt2 input")
    h, w = x.shape[-2:]
    a_rows = jnp.asarray(_analysis_matrix(wavelet, h), x.dtype)
    a_cols = jnp.asarray(_analysis_matrix(wavelet, w), x.dtype)
    y = jnp.matmul(a_rows, jnp.matmul(x, a_cols.T, precision=_HIGHEST), precision=_HIGHEST)
    mh, mw = a_rows.shape[0] // 2, a_cols.shape[0] // 2
    c_a, c_v = y[..., :mh, :mw], y[..., :mh, mw:]
    c_h, c_d = y[..., mh:, :mw], y[..., mh:, mw:]
    return c_a, (c_h, c_v, c_d)


def idwt2(coeffs, wavelet: str, mode: str = MODE) -> Float[Array, "*batch 2h 2w"]:
    """Single-level 2-D inverse DWT, equal to ``pywt.idwt2(coeffs, wavelet, mode='periodization')``.

    Args:
        coeffs: ``(cA, (cH, cV, cD))``, all of one shape (..., h, w); any entry, or the
            whole details tuple, may be None (zeros), but not everything.
        wavelet: wavelet name (static).
        mode: must be "periodization".

    Returns:
        (..., 2h, 2w) array.
    """
    _check_mode(mode)
    wavelet = _check_name(wavelet)
    c_a, (c_h, c_v, c_d) = _unpack_level(coeffs, "idwt2 coefficients")
    parts = [c_a, c_h, c_v, c_d]
    present = [p for p in parts if p is not None]
    if not present:
        raise ValueError("idwt2: all coefficients are None")
    present = [_as_plane_array(p, "idwt2 coefficient") for p in present]
    shape = present[0].shape
    if any(p.shape != shape for p in present):
        raise ValueError(f"idwt2: all coefficients must have one shape, got {[p.shape for p in present]}")
    dtype = functools.reduce(jnp.promote_types, [p.dtype for p in present])
    zeros = jnp.zeros(shape, dtype)
    it = iter(present)
    c_a, c_h, c_v, c_d = [zeros if p is None else next(it).astype(dtype) for p in parts]
    return _idwt2_arrays(c_a, c_h, c_v, c_d, wavelet)


def _unpack_level(coeffs, what: str):
    try:
        c_a, details = coeffs
        c_h, c_v, c_d = (None, None, None) if details is None else details
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be (cA, (cH, cV, cD)), as dwt2 returns") from None
    return c_a, (c_h, c_v, c_d)


def _idwt2_arrays(c_a, c_h, c_v, c_d, wavelet: str) -> jax.Array:
    mh, mw = c_a.shape[-2:]
    s_rows = jnp.asarray(_synthesis_matrix(wavelet, mh), c_a.dtype)
    s_cols = jnp.asarray(_synthesis_matrix(wavelet, mw), c_a.dtype)
    y = jnp.concatenate(
        [jnp.concatenate([c_a, c_v], axis=-1), jnp.concatenate([c_h, c_d], axis=-1)], axis=-2
    )
    return jnp.matmul(s_rows, jnp.matmul(y, s_cols.T, precision=_HIGHEST), precision=_HIGHEST)


def wavedec2(x: Float[Array, "*batch H W"], wavelet: str, level: int | None = None, mode: str = MODE) -> list:
    """Multi-level 2-D DWT, equal to ``pywt.wavedec2(x, wavelet, mode='periodization', level=level)``.

    Args:
        x: (..., H, W) array; float32 unless it is float64 (with x64 enabled).
        wavelet: wavelet name (static).
        level: number of levels (static), >= 0; None means ``max_level(x.shape, wavelet)``.
            Above ``max_level`` it works (filters wrap around) but warns, as pywt does.
        mode: must be "periodization".

    Returns:
        ``[cA_n, (cH_n, cV_n, cD_n), ..., (cH_1, cV_1, cD_1)]``; level k's arrays are
        (..., h_k, w_k) with h_k = ceil(h_{k-1} / 2), h_0 = H.
    """
    _check_mode(mode)
    wavelet = _check_name(wavelet)
    x = _as_plane_array(x, "wavedec2 input")
    level = _check_level(level, x.shape[-2:], wavelet)
    details = []
    c_a = x
    for _ in range(level):
        c_a, d = dwt2(c_a, wavelet)
        details.append(d)
    return [c_a] + details[::-1]


def waverec2(coeffs: Sequence, wavelet: str, mode: str = MODE) -> Float[Array, "*batch H2 W2"]:
    """Multi-level 2-D inverse DWT, equal to ``pywt.waverec2(coeffs, wavelet, mode='periodization')``.

    Args:
        coeffs: ``[cA_n, (cH_n, cV_n, cD_n), ..., (cH_1, cV_1, cD_1)]`` as ``wavedec2`` returns.
            A detail entry may be None (zeros), or a whole detail tuple may be None, which
            pywt does not allow; e.g. setting the finest level to None decodes a coarse plane.
        wavelet: wavelet name (static).
        mode: must be "periodization".

    Returns:
        (..., 2 h_1, 2 w_1): for an odd-sized input plane this is one row / column larger
        than the input (the repeated last row / column), as in pywt; crop with [..., :H, :W].
    """
    _check_mode(mode)
    wavelet = _check_name(wavelet)
    if not isinstance(coeffs, (list, tuple)) or len(coeffs) < 1:
        raise ValueError("waverec2 expects a non-empty list [cA_n, (cH_n, cV_n, cD_n), ..., (cH_1, cV_1, cD_1)]")
    c_a = _as_plane_array(coeffs[0], "waverec2 approximation cA_n")
    n = len(coeffs) - 1
    for i, d in enumerate(coeffs[1:]):
        lvl = n - i
        if d is None:
            d = (None, None, None)
        if not isinstance(d, (list, tuple)) or len(d) != 3:
            raise ValueError(f"waverec2: level {lvl} details must be a 3-tuple (cH, cV, cD), got {type(d).__name__}")
        d = [None if c is None else _as_plane_array(c, f"waverec2 level {lvl} detail") for c in d]
        shapes = [c.shape for c in d if c is not None]
        if shapes:
            if any(s != shapes[0] for s in shapes):
                raise ValueError(f"waverec2: level {lvl} details have different shapes {shapes}")
            target = shapes[0]
            if target[:-2] != c_a.shape[:-2]:
                raise ValueError(
                    f"waverec2: level {lvl} details have leading axes {target[:-2]}, the approximation {c_a.shape[:-2]}"
                )
            crop = []
            for a_len, d_len in zip(c_a.shape[-2:], target[-2:]):
                if a_len not in (d_len, d_len + 1):
                    raise ValueError(
                        f"waverec2: level {lvl} details have plane shape {target[-2:]}, which does not "
                        f"match the approximation's {c_a.shape[-2:]} (equal, or one smaller for odd sizes)"
                    )
                crop.append(d_len)
            c_a = c_a[..., : crop[0], : crop[1]]
        dtype = functools.reduce(jnp.promote_types, [c.dtype for c in d if c is not None], c_a.dtype)
        c_a = c_a.astype(dtype)
        zeros = jnp.zeros(c_a.shape, dtype)
        c_h, c_v, c_d = [zeros if c is None else c.astype(dtype) for c in d]
        c_a = _idwt2_arrays(c_a, c_h, c_v, c_d, wavelet)
    return c_a
