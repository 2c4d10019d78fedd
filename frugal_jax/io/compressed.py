"""Compressed fields: near-zero coefficients dropped, the rest stored sparsely, LZMA over everything.

WavePlanes' compression: after training, wavelet coefficients with |c| below a threshold
are set to zero; each coefficient array is stored as a bit mask of its non-zeros plus
their float32 values, every other array (decoder weights, box) densely, and the whole
container is LZMA-compressed. Loading rebuilds the field for rendering.

Which arrays are thresholded: the leaves under a ``coeffs`` attribute of the field
(:class:`frugal_jax.fields.waveplanes.WavePlanes`); a field without one (K-Planes) is
stored densely, so its size is plain LZMA of its float32 arrays.
"""

from __future__ import annotations

import io
import lzma
import os
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .rundir import atomic_write_bytes

MAGIC = b"FJXZ1\n"


def _leaves(field):
    """(path string, array) of the field's array leaves, and the treedef to rebuild it."""
    params, static = eqx.partition(field, eqx.is_array)
    flat, treedef = jax.tree_util.tree_flatten_with_path(params)
    return [(jax.tree_util.keystr(p), np.asarray(x)) for p, x in flat], treedef, static


def _is_coefficient(path: str) -> bool:
    return path.startswith(".coeffs")


def threshold_coefficients(field, threshold: float):
    """The field with every stored wavelet coefficient of magnitude below ``threshold`` set to 0."""
    def cut(path, x):
        if _is_coefficient(jax.tree_util.keystr(path)):
            return jnp.where(jnp.abs(x) < threshold, 0.0, x).astype(x.dtype)
        return x
    params, static = eqx.partition(field, eqx.is_array)
    return eqx.combine(jax.tree_util.tree_map_with_path(cut, params), static)


def raw_bytes(field) -> int:
    """Bytes of the field's arrays stored densely (the uncompressed model size)."""
    return int(sum(x.nbytes for _, x in _leaves(field)[0]))


def encode(field, threshold: float) -> tuple[bytes, dict]:
    """Compressed bytes of ``field`` after thresholding, and statistics (kept fraction of coefficients)."""
    arrays, kept, total = {}, 0, 0
    for i, (path, x) in enumerate(_leaves(field)[0]):
        arrays[f"s{i}"] = np.asarray(x.shape, np.int64)
        if _is_coefficient(path):
            nz = np.abs(x) >= threshold
            arrays[f"m{i}"] = np.packbits(nz.ravel())
            arrays[f"v{i}"] = x[nz].astype(np.float32)
            kept, total = kept + int(nz.sum()), total + nz.size
        else:
            arrays[f"d{i}"] = x
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = MAGIC + lzma.compress(buf.getvalue(), preset=9)
    return data, {"kept_coefficients": kept, "total_coefficients": total,
                  "kept_fraction": kept / total if total else 1.0}


def save_compressed(path: str | os.PathLike, field, threshold: float) -> dict:
    """Write the compressed field to ``path`` atomically.

    Returns:
        dict with raw_bytes, compressed_bytes, ratio (raw / compressed), threshold and the kept
        fraction of coefficients.
    """
    data, stats = encode(field, threshold)
    atomic_write_bytes(path, data)
    raw = raw_bytes(field)
    return {"raw_bytes": raw, "compressed_bytes": len(data), "ratio": raw / len(data), "threshold": threshold,
            **stats}


def load_compressed(path: str | os.PathLike, like):
    """Read a compressed field written by :func:`save_compressed`; ``like`` gives its structure and shapes.

    Raises:
        ValueError: naming the file, if it is not such a file, is truncated or corrupt, or does not match ``like``.
    """
    path = Path(path)
    blob = path.read_bytes()
    if not blob.startswith(MAGIC):
        raise ValueError(f"{path}: not a frugal_jax compressed field (bad header)")
    try:
        arrays = dict(np.load(io.BytesIO(lzma.decompress(blob[len(MAGIC):]))))
    except (lzma.LZMAError, EOFError, ValueError, OSError) as e:
        raise ValueError(f"{path}: truncated or corrupt compressed field ({e})") from None
    leaves, treedef, static = _leaves(like)
    out = []
    for i, (name, ref) in enumerate(leaves):
        shape = tuple(int(n) for n in arrays.get(f"s{i}", ()))
        if f"s{i}" in arrays and shape != ref.shape:
            raise ValueError(f"{path}: array {name} has shape {shape}, the model expects {ref.shape}")
        if f"m{i}" in arrays:
            mask = np.unpackbits(arrays[f"m{i}"], count=ref.size).astype(bool)
            values = arrays[f"v{i}"]
            if mask.sum() != values.size:
                raise ValueError(f"{path}: array {name}: mask and values disagree ({mask.sum()} vs {values.size})")
            x = np.zeros(ref.size, np.float32)
            x[mask] = values
            x = x.reshape(ref.shape)
        elif f"d{i}" in arrays:
            x = arrays[f"d{i}"]
        else:
            raise ValueError(f"{path}: array {i} ({name}) is missing; the file holds another model")
        out.append(jnp.asarray(x, ref.dtype))
    if len([k for k in arrays if k[0] in "md"]) != len(leaves):
        raise ValueError(f"{path}: holds {len(arrays)} arrays, the model has {len(leaves)}; another model")
    return eqx.combine(jax.tree_util.tree_unflatten(treedef, out), static)
