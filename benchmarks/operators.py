"""Benchmark: the two sparse operators (fibres, then Shepard reconstruction) on a TNG-sized cube.

A 300 x 300 x 250 float32 LOSVD cube (synthetic exponential disc, 0.2 kpc
pixels, +-500 km/s in 4 km/s channels) at z = 0.03 is integrated through the
381 fibres of a MaNGA N127 bundle (3 dithers) and reconstructed with
modified Shepard onto 74 x 74 spaxels:

    rss = rifs_xr.observe_fibres(cube, IFUDesign.manga("N127"), redshift=0.03[, seeing=1.5])
    out = rifs_xr.reconstruct(rss)

Each stage is timed in two parts -- building (the call: geometry, sparse
weights, the lazy graph) and applying (``.compute()``) -- and, side by side in
the same run, one plain pass over the input (``cube.flux.sum()``), the floor
for anything that reads the cube.  Then the same with 1.5" seeing folded into
the fibre operator.

Run: ``.venv/bin/python benchmarks/operators.py [--repeat 3]`` (best of the repeats).
Reference: the public reference implementation needs 36 s for these two
stages (48 s with seeing); target: well under 1 s for both together.
"""

from __future__ import annotations

import argparse
import os
import time

import dask
import numpy as np

import rifs_xr
from rifs_xr.designs import IFUDesign
from rifs_xr.synthetic import exponential_disc


def _timed(func, repeat: int) -> tuple[tuple[float, float], object]:
    """(first, best) wall-clock time of ``repeat`` calls, and the last result."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = func()
        times.append(time.perf_counter() - t0)
    return (times[0], min(times)), out


def run(cube, design, seeing, repeat: int) -> dict[str, tuple[float, float]]:
    times: dict[str, tuple[float, float]] = {}
    times["fibres: build"], lazy_rss = _timed(
        lambda: rifs_xr.observe_fibres(cube, design, redshift=0.03, seeing=seeing), repeat
    )
    times["fibres: apply"], rss = _timed(lambda: lazy_rss.compute(), repeat)
    times["reconstruct: build"], lazy_cube = _timed(lambda: rifs_xr.reconstruct(rss), repeat)
    times["reconstruct: apply"], out = _timed(lambda: lazy_cube.compute(), repeat)
    times["both stages"] = tuple(sum(t[i] for t in times.values()) for i in range(2))
    assert out.flux.shape == (cube.sizes["channel"], 74, 74), out.flux.shape
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    galaxy = exponential_disc(n_pixels=300, pixel_scale_kpc=0.2, vlim_kms=500, delv_kms=4, dtype=np.float32)
    cube = galaxy.to_dataset()
    design = IFUDesign.manga("N127")
    print(f"cube {dict(cube.sizes)} {cube.flux.dtype}, chunks {cube.flux.chunks[0]}; design N127"
          f" ({design.fibres().sizes['fibre']} fibres); {os.cpu_count()} cores")
    with dask.config.set(scheduler="threads"):
        floor, _ = _timed(lambda: cube.flux.sum().compute(), args.repeat)
        plain = run(cube, design, None, args.repeat)
        seeing = run(cube, design, 1.5, args.repeat)
    np_floor, _ = _timed(lambda: galaxy.losvd.sum(), args.repeat)
    print()
    print(f"{'stage [s]':28s} {'no seeing':>10s} {'(first)':>9s} {'seeing 1.5\"':>13s} {'(first)':>9s}")
    for key in plain:
        print(f"{key:28s} {plain[key][1]:10.3f} {plain[key][0]:9.3f} {seeing[key][1]:13.3f} {seeing[key][0]:9.3f}")
    print(f"{'floor: cube.flux.sum()':28s} {floor[1]:10.3f} {floor[0]:9.3f}")
    print(f"{'floor: numpy losvd.sum()':28s} {np_floor[1]:10.3f} {np_floor[0]:9.3f}")
    print(f"\nboth stages / dask floor: {plain['both stages'][1] / floor[1]:.1f}x (no seeing),"
          f" {seeing['both stages'][1] / floor[1]:.1f}x (seeing); reference implementation: 36 s / 48 s")
    print(f"(best of {args.repeat}, first call in brackets; load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
