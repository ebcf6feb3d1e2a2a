"""The demo: a synthetic rotating disc observed with MaNGA and SAMI, figures written to PNG.

Run with ``make demo`` (or ``python pipelines/demo.py --out demo_output``).

1. builds a synthetic disc galaxy (rifs_xr.synthetic) and opens it as a cube;
2. draws the MaNGA designs over its surface-density map (paper Fig. 2 style);
3. observes it with the MaNGA chain (seeing, N-fibre bundle chosen by the
   survey rule, LSF, Shepard) and with SAMI (drizzle), and writes ideal vs
   observed maps of surface density, velocity and dispersion (paper Fig. 4);
4. writes the MaNGA observation to Zarr and reopens it lazily.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import rifs_xr
from rifs_xr import IFUDesign, Placement, moments, observe
from rifs_xr.plotting import plot_designs_over_map, plot_moment_comparison
from rifs_xr.synthetic import exponential_disc


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="demo_output", help="output directory (default demo_output)")
    parser.add_argument("--redshift", type=float, default=0.03)
    parser.add_argument("--seeing", type=float, default=1.5, help="seeing FWHM in arcsec at 5400 Angstrom")
    parser.add_argument("--seed", type=int, default=2022)
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()

    galaxy = exponential_disc(
        n_pixels=150, pixel_scale_kpc=0.2, scale_length_kpc=3.0, inclination_deg=60.0, position_angle_deg=-60.0,
        v_max_kms=220.0, dispersion_kms=90.0, galaxy_id="demo-disc",
    )
    cube = galaxy.to_dataset()
    ideal = moments(cube).compute()
    placement = Placement(redshift=args.redshift)
    print(f"galaxy {galaxy.galaxy_id}: {cube.sizes['channel']} channels x {cube.sizes['y']} x {cube.sizes['x']} pixels,"
          f" R_half = {galaxy.r_half_kpc:.2f} kpc; at z = {args.redshift}: {placement.kpc_per_arcsec:.3f} kpc/arcsec")

    designs = [IFUDesign.manga(name) for name in ("N19", "N37", "N61", "N91", "N127")]
    path = os.path.join(args.out, "designs_over_disc.png")
    plot_designs_over_map(ideal, designs, kpc_per_arcsec=placement.kpc_per_arcsec, path=path)
    print(f"wrote {path}")

    # the survey rule (Primary sample: 1.5 R_eff): footprint closest to 2 * 1.5 * R_eff
    r_eff_arcsec = galaxy.r_half_kpc / placement.kpc_per_arcsec
    target = 2 * 1.5 * r_eff_arcsec
    design = min(designs, key=lambda d: abs(d.footprint_diameter_arcsec - target))
    print(f"primary-sample target footprint {target:.1f}\" -> {design.name}")

    for label, dsn, recon in (("manga", design, "shepard"), ("sami", IFUDesign.sami(), "drizzle")):
        t = time.perf_counter()
        obs = observe(cube, design=dsn, redshift=args.redshift, seeing=args.seeing, reconstruction=recon,
                      lsf="auto", seed=args.seed)
        observed = moments(obs.cube).compute()
        path = os.path.join(args.out, f"ideal_vs_observed_{label}.png")
        plot_moment_comparison(
            ideal, observed, kpc_per_arcsec=placement.kpc_per_arcsec,
            footprint_diameter_arcsec=dsn.footprint_diameter_arcsec,
            title=f"{galaxy.galaxy_id} with {dsn.name} ({recon}), z = {args.redshift}, seeing {args.seeing}\"", path=path,
        )
        print(f"{label}: {obs.rss.sizes['fibre']} fibre spectra -> {obs.cube.sizes['y']} x {obs.cube.sizes['x']} spaxels"
              f" in {time.perf_counter() - t:.2f} s; wrote {path}")
        if label == "manga":
            store = os.path.join(args.out, "demo_observation.zarr")
            obs.to_zarr(store, overwrite=True)
            back = rifs_xr.open_observation(store)
            same = np.array_equal(back.cube.flux.values, obs.cube.flux.values)
            print(f"wrote {store} and reopened it lazily (identical: {same})")
    print(f"demo finished in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
