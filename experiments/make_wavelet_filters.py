"""Write ``frugal_jax/wavelet_filters.json``: the wavelet filter banks, taken from PyWavelets.

``frugal_jax.wavelets`` must not depend on PyWavelets at run time, so the filter banks it
uses are stored in the package as a data file, and PyWavelets (a test extra) is the
oracle that writes it. The test suite checks the file against ``pywt.Wavelet(name)``.

For every stored name the file holds ``pywt.Wavelet(name).filter_bank`` in float64
(``dec_lo``, ``dec_hi``, ``rec_lo``, ``rec_hi``; Python's float repr round-trips exactly),
and ``orthogonal`` (PyWavelets' flag). The families are haar, db1..db20, sym2..sym20,
coif1..coif17 and every biorthogonal (bior) and reverse-biorthogonal (rbio) wavelet.

Usage::

    .venv/bin/python experiments/make_wavelet_filters.py [--out frugal_jax/wavelet_filters.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pywt

DEFAULT_OUT = Path(__file__).resolve().parent.parent / "frugal_jax" / "wavelet_filters.json"


def wavelet_names() -> list[str]:
    """The names to store, in a stable order (family, then order)."""
    names = ["haar"]
    names += [f"db{k}" for k in range(1, 21)]
    names += [f"sym{k}" for k in range(2, 21)]
    names += [f"coif{k}" for k in range(1, 18)]
    names += pywt.wavelist("bior")
    names += pywt.wavelist("rbio")
    return names


def filter_entry(name: str) -> dict:
    """One wavelet's filter bank and orthogonality flag, as PyWavelets defines them."""
    w = pywt.Wavelet(name)
    dec_lo, dec_hi, rec_lo, rec_hi = w.filter_bank
    return {
        "orthogonal": bool(w.orthogonal),
        "dec_lo": [float(v) for v in dec_lo],
        "dec_hi": [float(v) for v in dec_hi],
        "rec_lo": [float(v) for v in rec_lo],
        "rec_hi": [float(v) for v in rec_hi],
    }


def render(names: list[str]) -> str:
    """The JSON text: one wavelet per line, so that diffs stay readable."""
    lines = [
        "{",
        f'  "source": "PyWavelets {pywt.__version__}: pywt.Wavelet(name).filter_bank, '
        'written by experiments/make_wavelet_filters.py",',
        '  "wavelets": {',
    ]
    for i, name in enumerate(names):
        sep = "," if i + 1 < len(names) else ""
        lines.append(f"    {json.dumps(name)}: {json.dumps(filter_entry(name))}{sep}")
    lines += ["  }", "}", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="where to write the JSON file")
    args = parser.parse_args(argv)
    names = wavelet_names()
    text = render(names)
    json.loads(text)  # must parse
    args.out.write_text(text)
    print(f"wrote {len(names)} wavelets to {args.out}")


if __name__ == "__main__":
    main()
