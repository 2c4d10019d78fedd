"""Checkpoints: equinox-serialised pytrees with a checked header, written atomically.

File layout (all of it covered by checksums, so a flipped byte anywhere is
caught)::

    b"FJAXCKPT"                      8 bytes, magic
    header length                    8 bytes, little-endian unsigned
    SHA-256 of the header            32 bytes
    header                           JSON, UTF-8
    payload                          eqx.tree_serialise_leaves of the array leaves

The header holds ``step``, ``meta``, the payload's length and SHA-256, and
one ``[path, shape, dtype]`` entry per array leaf, so that a checkpoint of
another model is refused with the leaves that differ rather than loaded
wrongly.

Only array leaves are saved (``eqx.partition(tree, eqx.is_array)``); the
other leaves (Python scalars, functions, static settings) come from the
``like`` pytree given at load. Typed PRNG keys are saved as their key data
and re-wrapped with the implementation of the matching ``like`` leaf.

Saving keeps the previous good checkpoint: ``ckpt.eqx`` is the newest,
``ckpt.prev.eqx`` the one before; :func:`load_latest` falls back to the
previous one when the newest is missing or damaged.
"""

from __future__ import annotations

import datetime
import hashlib
import io
import json
import os
import struct
import warnings
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .rundir import fsync_dir, to_jsonable, write_temp

__all__ = [
    "CHECKPOINT_NAME",
    "CheckpointError",
    "inspect_checkpoint",
    "inspect_latest",
    "load_checkpoint",
    "load_latest",
    "previous_path",
    "save_checkpoint",
]

MAGIC = b"FJAXCKPT"
FORMAT_VERSION = 1
CHECKPOINT_NAME = "ckpt.eqx"
_PREFIX = len(MAGIC) + 8 + 32


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded: damaged, truncated or of another pytree.

    Attributes:
        path: the checkpoint file.
        reason: what is wrong with it, in words.
    """

    def __init__(self, path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class _Meta(dict):
    """A checkpoint's ``meta``: a missing key raises :class:`CheckpointError` naming the file.

    A method rebuilding its shapes from ``meta`` (``like_tree``) then refuses a checkpoint of
    another method or version with the file and the key, not a bare ``KeyError``.
    """

    path: Path | None = None

    def __missing__(self, key):
        raise CheckpointError(self.path, f"meta has no key {key!r} (a checkpoint of another method or "
                                         f"version?); it holds {sorted(self)}")


def previous_path(path: str | os.PathLike) -> Path:
    """``run/ckpt.eqx`` -> ``run/ckpt.prev.eqx``: where the previous checkpoint is kept."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def _resolve(path: str | os.PathLike) -> Path:
    path = Path(path)
    return path / CHECKPOINT_NAME if path.is_dir() else path


def _is_key(x) -> bool:
    return jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _describe(arrays) -> list[list]:
    """One ``[path, shape, dtype]`` entry per array leaf, in flattening order."""
    flat = jax.tree_util.tree_flatten_with_path(arrays)[0]
    return [[jax.tree_util.keystr(p), list(x.shape), str(x.dtype)] for p, x in flat]


def _encode_keys(arrays):
    return jax.tree_util.tree_map(lambda x: jax.random.key_data(x) if _is_key(x) else x, arrays)


def _decode_keys(loaded, like):
    def decode(x, ref):
        return jax.random.wrap_key_data(x, impl=jax.random.key_impl(ref)) if _is_key(ref) else x

    return jax.tree_util.tree_map(decode, loaded, like)


def _build(pytree, step: int, meta: dict | None) -> bytes:
    arrays, _ = eqx.partition(pytree, eqx.is_array)
    buf = io.BytesIO()
    eqx.tree_serialise_leaves(buf, _encode_keys(arrays))
    payload = buf.getvalue()
    header = {
        "format_version": FORMAT_VERSION,
        "step": int(step),
        "meta": to_jsonable(meta or {}),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(),
        "payload_bytes": len(payload),
        "payload_sha256": hashlib.sha256(payload).hexdigest(),
        "leaves": _describe(arrays),
    }
    head = json.dumps(header, allow_nan=False).encode("utf-8")
    return MAGIC + struct.pack("<Q", len(head)) + hashlib.sha256(head).digest() + head + payload


def _parse(path: Path) -> tuple[dict, bytes]:
    """Read and verify a checkpoint file; return its header and payload."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    data = path.read_bytes()
    if len(data) < _PREFIX:
        raise CheckpointError(path, f"truncated: {len(data)} bytes, shorter than the {_PREFIX}-byte prefix")
    if data[: len(MAGIC)] != MAGIC:
        raise CheckpointError(path, "not a frugal_jax checkpoint (bad magic bytes)")
    (head_len,) = struct.unpack("<Q", data[len(MAGIC) : len(MAGIC) + 8])
    head_sha = data[len(MAGIC) + 8 : _PREFIX]
    head = data[_PREFIX : _PREFIX + head_len]
    if len(head) != head_len:
        raise CheckpointError(path, f"truncated header: expected {head_len} bytes, found {len(head)}")
    if hashlib.sha256(head).digest() != head_sha:
        raise CheckpointError(path, "header checksum mismatch (file is corrupted)")
    header = json.loads(head.decode("utf-8"))
    if isinstance(header.get("meta"), dict):
        header["meta"] = _Meta(header["meta"])
        header["meta"].path = path
    if header.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(path, f"unsupported format version {header.get('format_version')}")
    payload = data[_PREFIX + head_len :]
    if len(payload) != header["payload_bytes"]:
        raise CheckpointError(
            path,
            f"truncated or padded payload: expected {header['payload_bytes']} bytes, found {len(payload)}",
        )
    if hashlib.sha256(payload).hexdigest() != header["payload_sha256"]:
        raise CheckpointError(path, "payload checksum mismatch (file is corrupted)")
    return header, payload


def inspect_checkpoint(path: str | os.PathLike) -> dict:
    """Verify a checkpoint's checksums and return its header, without a ``like`` pytree.

    Args:
        path: the checkpoint file (or a folder holding ``ckpt.eqx``).

    Returns:
        dict with ``step``, ``meta``, ``leaves`` (``[path, shape, dtype]``),
        ``payload_bytes``, ``payload_sha256``, ``created``, ``format_version``.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: the file is damaged or not a checkpoint.
    """
    return _parse(_resolve(path))[0]


def inspect_latest(folder: str | os.PathLike, name: str = CHECKPOINT_NAME) -> dict:
    """The header of the checkpoint :func:`load_latest` will load: ``name`` if it verifies, else its ``.prev``.

    Raises:
        FileNotFoundError / CheckpointError: ``name``'s own error when there is no ``.prev``;
        CheckpointError (both reasons given) when both are damaged.
    """
    newest = Path(folder) / name
    try:
        return inspect_checkpoint(newest)
    except (CheckpointError, FileNotFoundError) as first:
        prev = previous_path(newest)
        if not prev.is_file():
            raise
        try:
            return inspect_checkpoint(prev)
        except CheckpointError as second:
            raise CheckpointError(newest, f"no loadable checkpoint: {first} | {second}") from second


def _structure_diff(saved: list, wanted: list, limit: int = 5) -> str:
    saved_d = {p: (s, d) for p, s, d in saved}
    wanted_d = {p: (s, d) for p, s, d in wanted}
    notes = [f"{p} missing from checkpoint" for p in wanted_d if p not in saved_d]
    notes += [f"{p} in checkpoint but not in like" for p in saved_d if p not in wanted_d]
    for p, (s, d) in wanted_d.items():
        if p in saved_d and saved_d[p] != (s, d):
            ss, sd = saved_d[p]
            notes.append(f"{p}: checkpoint has {sd}{ss}, like has {d}{s}")
    if not notes:
        notes = ["leaf order differs"]
    more = f" (and {len(notes) - limit} more)" if len(notes) > limit else ""
    return "; ".join(notes[:limit]) + more


def load_checkpoint(path: str | os.PathLike, like_pytree) -> tuple[Any, int, dict]:
    """Load a checkpoint into the structure of ``like_pytree``.

    Args:
        path: the checkpoint file (or a folder holding ``ckpt.eqx``).
        like_pytree: a pytree of the same structure, with arrays of the saved
            shapes and dtypes (their values are ignored), e.g. a freshly
            initialised model and optimiser state.

    Returns:
        ``(pytree, step, meta)``: the loaded pytree (array leaves from the
        file, the other leaves from ``like_pytree``), the saved step and the
        saved ``meta`` dict.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: the file is damaged, truncated, or holds a pytree of
            another structure (the message lists the leaves that differ).
    """
    path = _resolve(path)
    header, payload = _parse(path)
    like_arrays, like_rest = eqx.partition(like_pytree, eqx.is_array)
    wanted = _describe(like_arrays)
    if header["leaves"] != wanted:
        raise CheckpointError(path, "structure differs from like_pytree: " + _structure_diff(header["leaves"], wanted))
    try:
        loaded = eqx.tree_deserialise_leaves(io.BytesIO(payload), _encode_keys(like_arrays))
    except Exception as e:  # the checksum passed, so this is a format problem
        raise CheckpointError(path, f"cannot deserialise payload ({e})") from e
    return eqx.combine(_decode_keys(loaded, like_arrays), like_rest), int(header["step"]), header["meta"]


def save_checkpoint(path: str | os.PathLike, pytree, step: int, meta: dict | None = None) -> Path:
    """Save ``pytree`` atomically, keeping the previous good checkpoint.

    The new file is written to a temporary file in the same folder and
    fsynced; then the current newest checkpoint, if it verifies, becomes
    ``<name>.prev.eqx`` and the temporary file replaces the newest. A crash
    at any point leaves a loadable newest or previous checkpoint.

    Args:
        path: the checkpoint file, e.g. ``run/ckpt.eqx`` (or a folder, which
            gets ``ckpt.eqx``); its folder must exist.
        pytree: any pytree (models, optax states, PRNG keys, static leaves).
        step: the training step it belongs to.
        meta: JSON-able extras (config hash, seconds so far, ...).

    Returns:
        The path written.
    """
    path = _resolve(path)
    blob = _build(pytree, step, meta)
    tmp = write_temp(path.parent, path.name, blob)
    try:
        if path.exists():
            try:
                _parse(path)
            except (CheckpointError, ValueError) as e:
                warnings.warn(f"replacing damaged checkpoint, previous kept as is: {e}", stacklevel=2)
            else:
                os.replace(path, previous_path(path))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def load_latest(folder: str | os.PathLike, like_pytree, name: str = CHECKPOINT_NAME) -> tuple[Any, int, dict]:
    """Load the newest good checkpoint in ``folder``: ``name``, else its ``.prev``.

    Args:
        folder: the folder holding the checkpoints.
        like_pytree: as :func:`load_checkpoint`.
        name: the newest checkpoint's file name.

    Returns:
        ``(pytree, step, meta)`` as :func:`load_checkpoint`. A warning names
        the damaged newest file when the previous one is used.

    Raises:
        FileNotFoundError: neither file exists.
        CheckpointError: both are damaged or mismatched (both reasons given).
    """
    newest = Path(folder) / name
    candidates = [newest, previous_path(newest)]
    if not any(p.is_file() for p in candidates):
        raise FileNotFoundError(f"{folder}: no checkpoint ({name} or {candidates[1].name})")
    problems = []
    for p in candidates:
        try:
            result = load_checkpoint(p, like_pytree)
        except (CheckpointError, FileNotFoundError) as e:
            problems.append(str(e))
            continue
        if problems:
            warnings.warn(f"falling back to {p.name}: {problems[0]}", stacklevel=2)
        return result
    raise CheckpointError(newest, "no loadable checkpoint: " + " | ".join(problems))
