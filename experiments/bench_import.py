"""Benchmark what an import costs: ``import frugal_jax`` and its heavier entry points, each in a fresh process.

Each statement runs ``--repeats`` times, interleaved (so load on the machine affects them alike),
as ``python -c STATEMENT`` with the interpreter's start-up measured apart (``python -c pass``) and
subtracted; the table quotes medians and the third-party libraries each statement loaded.

Usage::

    .venv/bin/python experiments/bench_import.py [--repeats 7] [--out experiments/results/imports]

Writes ``imports.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

STATEMENTS = ("pass", "import frugal_jax", "import jax.numpy", "import frugal_jax.methods", "import frugal_jax.runs",
              "import frugal_jax.cli")
WATCHED = ("jax", "trimesh", "embreex", "manifold3d", "pymeshlab", "xatlas", "matplotlib", "scipy", "skimage")


def timed(statement: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", statement], check=True)
    return time.perf_counter() - t0


def loaded(statement: str) -> list[str]:
    code = f"{statement}\nimport json, sys\nprint(json.dumps([m for m in {WATCHED!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--out", default="experiments/results/imports")
    args = p.parse_args(argv)
    for s in STATEMENTS:  # a first pass that fills the OS file cache; not counted
        timed(s)
    times = {s: [] for s in STATEMENTS}
    for _ in range(args.repeats):
        for s in STATEMENTS:
            times[s].append(timed(s))
    start = statistics.median(times["pass"])
    lines = [f"Median of {args.repeats} fresh processes each, interpreter start-up ({start:.3f} s) subtracted; "
             f"Python {sys.version.split()[0]}.", "",
             "| statement | seconds | third-party libraries it loads |", "|---|---|---|"]
    for s in STATEMENTS[1:]:
        libs = ", ".join(loaded(s)) or "none"
        lines.append(f"| `{s}` | {statistics.median(times[s]) - start:.2f} | {libs} |")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "imports.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
