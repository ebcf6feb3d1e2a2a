#!/usr/bin/env python
"""Make the MaNGA redshift quantile tables shipped in ``rifs_xr/data``.

The package draws survey redshifts by inverse-CDF interpolation of a compact
quantile table per MaNGA sample (Primary, Secondary, Colour-Enhanced).  This
script derives those tables from the NSA redshifts of the MaNGA targets
(``manga_redshifts_<sample>.txt``, one redshift per line; see the README of
the data directory for provenance) and writes them, with their provenance, to
``rifs_xr/data/manga_redshift_quantiles.json``.

The table of each sample holds the empirical quantiles (numpy's default
"linear" definition) at ``N`` equally spaced probabilities from 0 to 1
(``N = 201`` by default: 0, 0.005, ..., 1), rounded to 8 significant digits
(the source values are single-precision numbers).  The first and last entries
are the sample's minimum and maximum redshift.  The output is deterministic
(no time stamps), so re-running the script on the same files reproduces the
committed file byte for byte; ``--check`` verifies that.

Usage (from the repository root)::

    python pipelines/make_redshift_tables.py                # reads ../shared/data
    python pipelines/make_redshift_tables.py /path/to/data  # another directory
    python pipelines/make_redshift_tables.py --check        # compare with the committed file

The package never reads the data directory at run time; only the JSON file
written here is package data.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA_DIR = REPO_ROOT / ".." / "shared" / "data"
DEFAULT_OUTPUT = REPO_ROOT / "rifs_xr" / "data" / "manga_redshift_quantiles.json"
#: Sample name -> source file name.
SOURCES = {
    "primary": "manga_redshifts_primary.txt",
    "secondary": "manga_redshifts_secondary.txt",
    "colour_enhanced": "manga_redshifts_colour_enhanced.txt",
}
DEFAULT_N_QUANTILES = 201
MAX_N_QUANTILES = 300
SIGNIFICANT_DIGITS = 8


def _round(values: np.ndarray, digits: int = SIGNIFICANT_DIGITS) -> list[float]:
    """Round to ``digits`` significant digits (monotone, so order is kept)."""
    return [float(f"{v:.{digits - 1}e}") for v in values]


def read_redshifts(path: Path) -> tuple[np.ndarray, int]:
    """Read one redshift per line; return the valid (finite, > 0) values and how many were dropped."""
    z = np.loadtxt(path, dtype=np.float64, ndmin=1)
    keep = np.isfinite(z) & (z > 0)
    return z[keep], int(z.size - np.count_nonzero(keep))


def build_tables(data_dir: Path, n_quantiles: int = DEFAULT_N_QUANTILES) -> dict:
    """Build the JSON-serialisable quantile tables from the files in ``data_dir``."""
    if not 2 <= n_quantiles <= MAX_N_QUANTILES:
        raise SystemExit(f"--n-quantiles must be in [2, {MAX_N_QUANTILES}], got {n_quantiles}")
    probabilities = np.linspace(0.0, 1.0, n_quantiles)
    samples = {}
    for sample, name in SOURCES.items():
        path = data_dir / name
        if not path.is_file():
            raise SystemExit(f"missing {path}: pass the directory holding {', '.join(SOURCES.values())}")
        z, dropped = read_redshifts(path)
        if z.size < 2:
            raise SystemExit(f"{path} holds fewer than 2 valid redshifts")
        q = np.quantile(z, probabilities)  # numpy's default ("linear") definition
        samples[sample] = {
            "source_file": name,
            "source_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "n_source": int(z.size),
            "n_dropped": dropped,
            "mean": float(f"{z.mean():.{SIGNIFICANT_DIGITS - 1}e}"),
            "redshift": _round(q),
        }
    return {
        "description": (
            "Quantiles of the NSA redshifts of MaNGA targets per sample (DR16 targeting catalogue, via"
            " RealSim-IFS); redshift[k] is the quantile at probabilities[k]. Draw by linear interpolation"
            " of the quantile function (inverse CDF)."
        ),
        "made_by": "pipelines/make_redshift_tables.py",
        "quantile_method": "numpy.quantile(method='linear')",
        "significant_digits": SIGNIFICANT_DIGITS,
        "probabilities": [float(p) for p in probabilities],
        "samples": samples,
    }


def dumps(tables: dict) -> str:
    """Deterministic JSON text."""
    return json.dumps(tables, indent=1, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "data_dir", nargs="?", type=Path, default=DEFAULT_DATA_DIR,
        help="directory holding manga_redshifts_*.txt (default: ../shared/data relative to the repo root)",
    )
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT, help="JSON file to write")
    parser.add_argument("--n-quantiles", type=int, default=DEFAULT_N_QUANTILES, help="quantiles per sample (<= 300)")
    parser.add_argument("--check", action="store_true", help="do not write; exit 1 if --output differs")
    args = parser.parse_args(argv)

    text = dumps(build_tables(args.data_dir.resolve(), args.n_quantiles))
    if args.check:
        current = args.output.read_text() if args.output.is_file() else ""
        if current != text:
            print(f"{args.output} is out of date; re-run {Path(__file__).name}", file=sys.stderr)
            return 1
        print(f"{args.output} is up to date")
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
