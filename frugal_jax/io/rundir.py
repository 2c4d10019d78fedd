"""Run directories: atomic JSON files, the training curve, and resume rules.

A run directory holds ``run.json`` (a marker: format, creation time and the
software and machine it was made with, :func:`environment`),
``config.json``, ``metrics.json``, ``curve.csv`` (step, seconds, loss terms,
test PSNR), renders, depth maps, meshes and checkpoints. Creating a run in a
folder that already holds files is refused unless the caller says whether
to resume it or overwrite it, so that no run is lost by accident.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import io
import json
import math
import os
import platform
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CurveWriter",
    "RunDir",
    "RunDirError",
    "atomic_write_bytes",
    "environment",
    "fsync_dir",
    "read_curve",
    "read_json",
    "to_jsonable",
    "write_json",
    "write_temp",
]

RUN_MARKER = "run.json"
RUN_FORMAT = "frugal_jax.run"
#: The packages whose versions :func:`environment` records.
ENV_PACKAGES = ("frugal_jax", "jax", "jaxlib", "equinox", "optax", "numpy", "scipy")


class RunDirError(ValueError):
    """A run directory that cannot be created, opened or resumed as asked."""


def to_jsonable(obj: Any) -> Any:
    """Convert ``obj`` to plain JSON types, recursively.

    NumPy and JAX scalars and arrays become numbers and (nested) lists,
    dataclasses become dicts, paths become strings, tuples and sets become
    lists, and non-finite floats become ``None`` (JSON has no NaN).

    Args:
        obj: the value to convert.

    Returns:
        A value made of dict, list, str, int, float, bool and None.

    Raises:
        TypeError: for values with no JSON form (functions, arbitrary objects).
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "__array__") or isinstance(obj, np.ndarray):  # JAX arrays too
        arr = np.asarray(obj)
        return to_jsonable(arr.item()) if arr.ndim == 0 else to_jsonable(arr.tolist())
    raise TypeError(f"to_jsonable: no JSON form for {type(obj).__name__}: {obj!r:.80}")


def environment() -> dict:
    """The software and machine a run is made with: Python, :data:`ENV_PACKAGES` (None where one is not
    installed), the OS, the CPU and the core count, and JAX's backend and device kind.

    A training's floating-point path can change with the machine or a package version, and a hash-grid
    field can then land in another minimum: written to ``run.json``, this says which runs to compare."""
    import jax  # the run itself imports it anyway; this module otherwise needs only NumPy

    def version(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    return {"python": platform.python_version(), "packages": {name: version(name) for name in ENV_PACKAGES},
            "os": platform.platform(), "machine": platform.machine(), "cpu": cpu_model(), "cores": os.cpu_count(),
            "backend": jax.default_backend(), "device": jax.devices()[0].device_kind}


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what :func:`platform.processor` says."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def fsync_dir(folder: str | os.PathLike) -> None:
    """fsync a folder so that a rename in it survives a crash (best effort)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_temp(folder: str | os.PathLike, name: str, data: bytes) -> Path:
    """Write ``data`` to a new temporary file in ``folder`` and fsync it.

    Args:
        folder: where the temporary file goes (the destination's folder, so
            that ``os.replace`` onto the destination is atomic).
        name: the destination's name, used in the temporary name.
        data: the bytes to write.

    Returns:
        Path of the temporary file; the caller replaces or removes it.
    """
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        os.unlink(tmp)
        raise
    return Path(tmp)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: temp file in the same folder, fsync, replace.

    A reader sees the old file or the new one, never a partial one.

    Args:
        path: destination; its folder must exist.
        data: the bytes to write.
    """
    path = Path(path)
    tmp = write_temp(path.parent, path.name, data)
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically (see :func:`atomic_write_bytes`).

    Args:
        path: destination file.
        obj: anything :func:`to_jsonable` converts.
    """
    text = json.dumps(to_jsonable(obj), indent=2, sort_keys=True, allow_nan=False)
    atomic_write_bytes(path, (text + "\n").encode("utf-8"))


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file, raising ``ValueError`` naming the file if it is invalid."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: invalid JSON ({e})") from e


# ------------------------------------------------------------------ curve.csv


def _curve_header(terms: Sequence[str]) -> list[str]:
    fixed = ("step", "seconds", "test_psnr")
    extra = [t for t in terms if t not in fixed]
    if len(set(extra)) != len(extra):
        raise ValueError(f"CurveWriter: duplicate column in {list(terms)}")
    return ["step", "seconds", *extra, "test_psnr"]


def _curve_rows(path: Path) -> list[list[str]]:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return list(csv.reader(f))
    except (UnicodeDecodeError, csv.Error) as e:
        raise RunDirError(f"{path}: cannot be read as a CSV curve ({e}); refusing to resume over it") from e


def curve_columns(path: str | os.PathLike) -> list[str] | None:
    """The term columns (between ``seconds`` and ``test_psnr``) of an existing ``curve.csv``, or None when
    there is none yet; a file that is no CSV curve is refused with :class:`RunDirError`."""
    path = Path(path)
    if not (path.is_file() and path.stat().st_size > 0):
        return None
    rows = _curve_rows(path)
    header = rows[0] if rows else []
    if header[:2] != ["step", "seconds"] or header[-1:] != ["test_psnr"]:
        raise RunDirError(f"{path}: header {header} differs from the expected ['step', 'seconds', ..., 'test_psnr']")
    return header[2:-1]


def _format_cell(value: Any) -> str:
    if value is None:
        return ""
    v = to_jsonable(value)
    if v is None:  # NaN / inf
        return ""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"CurveWriter: value {value!r} is not a number")
    return repr(v)


class CurveWriter:
    """Appends rows to ``curve.csv``: ``step, seconds, <terms...>, test_psnr``.

    The header is fixed when the file is created; a row may leave any column
    but ``step`` empty (written as an empty cell). Each row is flushed as it
    is written, so a crash loses at most the row being written.

    Args:
        path: the CSV file.
        terms: names of the loss-term columns, between ``seconds`` and
            ``test_psnr``.
        resume_step: if given and the file exists, reopen it: check that its
            header matches, drop the rows with ``step > resume_step`` (written
            after the checkpoint being resumed) and append after the rest.
            If None, the file must not exist yet (or be empty).

    Example::

        with CurveWriter(run / "curve.csv", ["total", "rgb"]) as curve:
            curve.write(step=100, seconds=3.2, total=0.1, rgb=0.08)
    """

    def __init__(self, path: str | os.PathLike, terms: Sequence[str], *, resume_step: int | None = None):
        self.path = Path(path)
        self.header = _curve_header(terms)
        exists = self.path.is_file() and self.path.stat().st_size > 0
        if exists and resume_step is None:
            raise RunDirError(f"{self.path}: curve exists; pass resume_step to append to it")
        if exists:
            self._truncate(int(resume_step))
        else:
            buf = io.StringIO()
            csv.writer(buf, lineterminator="\n").writerow(self.header)
            atomic_write_bytes(self.path, buf.getvalue().encode("utf-8"))
        self._file = open(self.path, "a", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file, lineterminator="\n")

    def _truncate(self, resume_step: int) -> None:
        rows = _curve_rows(self.path)
        if not rows or rows[0] != self.header:
            raise RunDirError(
                f"{self.path}: header {rows[0] if rows else []} differs from the expected {self.header}"
            )
        kept = [rows[0]]
        for row in rows[1:]:
            if not row:
                continue
            if len(row) != len(self.header):  # a row cut short by a crash
                continue
            try:
                step = int(float(row[0]))
            except ValueError:
                continue
            if step <= resume_step:
                kept.append(row)
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(kept)
        atomic_write_bytes(self.path, buf.getvalue().encode("utf-8"))

    def write(self, step: int, seconds: float | None = None, **values: Any) -> None:
        """Append one row and flush it.

        Args:
            step: the training step.
            seconds: wall-clock seconds of training so far.
            **values: loss terms and ``test_psnr``; unknown names are refused.
        """
        unknown = set(values) - set(self.header)
        if unknown:
            raise KeyError(f"{self.path}: no column for {sorted(unknown)}; header is {self.header}")
        row = {"step": int(step), "seconds": seconds, **values}
        self._csv.writerow([_format_cell(row.get(name)) for name in self.header])
        self._file.flush()

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        if not self._file.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()

    def __enter__(self) -> CurveWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_curve(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read ``curve.csv`` into columns.

    Args:
        path: the CSV file.

    Returns:
        dict column name -> float64 array ``(rows,)``, NaN for empty cells.
    """
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as f:
        rows = [r for r in csv.reader(f) if r]
    if not rows:
        raise ValueError(f"{path}: empty curve file")
    header, body = rows[0], rows[1:]
    cols: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        cols[name] = np.array(
            [float(r[j]) if j < len(r) and r[j] != "" else np.nan for r in body], dtype=np.float64
        )
    return cols


# ------------------------------------------------------------------ run dir


def _is_run(folder: Path) -> bool:
    return (folder / RUN_MARKER).is_file() or (folder / "config.json").is_file()


class RunDir:
    """A run directory, created fresh or reopened to resume.

    Use :meth:`create`; ``RunDir(path)`` opens an existing run without checks.

    Attributes:
        path: the folder.
        resumed: True when it was reopened (it held a run), False when new.
    """

    def __init__(self, path: str | os.PathLike, resumed: bool = False):
        self.path = Path(path)
        self.resumed = resumed

    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        *,
        resume: bool = False,
        overwrite: bool = False,
        config: Any = None,
    ) -> RunDir:
        """Create (or reopen) a run directory.

        Args:
            path: the folder; created with its parents if missing.
            resume: reopen the run this folder holds; a missing or empty folder
                simply starts a new run.
            overwrite: delete the run this folder holds and start afresh.
                Folders that hold files but no run are never deleted.
            config: if given, written to ``config.json`` (on resume it is
                written too, so the folder shows the config now in force).

        Returns:
            The run directory, with ``resumed`` telling which case happened.

        Raises:
            RunDirError: the folder holds files and neither flag allows it,
                it holds files that are not a run, or both flags are set.
        """
        if resume and overwrite:
            raise RunDirError(f"{path}: choose resume or overwrite, not both")
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise RunDirError(f"{path}: exists and is not a folder")
        occupied = path.is_dir() and any(path.iterdir())
        resumed = False
        if occupied:
            if not _is_run(path):
                raise RunDirError(
                    f"{path}: folder holds files but no run ({RUN_MARKER} / config.json); "
                    "refusing to use it"
                )
            if overwrite:
                shutil.rmtree(path)
            elif resume:
                resumed = True
            else:
                raise RunDirError(
                    f"{path}: already holds a run; pass resume=True to continue it "
                    "or overwrite=True to replace it"
                )
        path.mkdir(parents=True, exist_ok=True)
        run = cls(path, resumed=resumed)
        if not resumed:
            now = datetime.datetime.now(datetime.timezone.utc).isoformat()
            write_json(path / RUN_MARKER, {"format": RUN_FORMAT, "version": 1, "created": now,
                                           "environment": environment()})
        if config is not None:
            run.write_config(config)
        return run

    def file(self, *parts: str) -> Path:
        """Path of a file in the run, creating the sub-folders it sits in.

        Args:
            *parts: path components relative to the run, e.g. ``("renders", "000.png")``.
        """
        p = self.path.joinpath(*parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def write_config(self, config: Any) -> None:
        """Write ``config.json`` atomically (dataclasses and dicts accepted)."""
        write_json(self.path / "config.json", config)

    def write_metrics(self, metrics: Mapping[str, Any]) -> None:
        """Write ``metrics.json`` atomically."""
        write_json(self.path / "metrics.json", metrics)

    def read_config(self) -> Any:
        """The run's ``config.json``."""
        return read_json(self.path / "config.json")

    def curve(self, terms: Sequence[str], resume_step: int | None = None) -> CurveWriter:
        """Open ``curve.csv`` for appending (see :class:`CurveWriter`).

        Args:
            terms: loss-term column names.
            resume_step: when resuming, the step of the checkpoint resumed from.
        """
        return CurveWriter(self.path / "curve.csv", terms, resume_step=resume_step)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r}, resumed={self.resumed})"
