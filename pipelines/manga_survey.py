"""A synthetic MaNGA survey of a directory of TNG LOSVD cubes, on a Dask cluster.

Usage::

    python pipelines/manga_survey.py TNG_DIR --out tng_survey.zarr                   # LocalCluster
    python pipelines/manga_survey.py TNG_DIR --out tng_survey.zarr --scheduler s.json  # any cluster
    python pipelines/manga_survey.py TNG_DIR --out tng_survey.zarr --slurm 20          # 20 SLURM jobs (dask-jobqueue)

Each FITS file is one galaxy seen along one sightline (TNG LOSVD layout:
``FOV_KPC``, ``FOVSIZE``, ``SUBID``, ``SNAPNUM``, ``AXIS``, data ``(Ny, Nx, Nv)``).
For every galaxy, sightline and sample (Primary 1.5 R_eff, Secondary 2.5 R_eff)
the plan draws a redshift from the sample's real MaNGA distribution, a seeing
from MaNGA's guide-star seeing (or ``--drpall``'s SEEMED column), and assigns the
bundle whose footprint is closest to 2 N_Reff R_eff; every observation is then
run as one task writing its own group of the store.  Rerunning resumes.
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("tng_dir", help="directory of TNG LOSVD FITS files")
    parser.add_argument("--out", required=True, help="survey store (a Zarr directory)")
    parser.add_argument("--seed", type=int, default=0, help="plan seed (default 0)")
    parser.add_argument("--samples", default="primary,secondary", help="comma-separated MaNGA samples")
    parser.add_argument("--drpall", default=None, help="MaNGA drpall FITS table to draw the seeing from (SEEMED)")
    parser.add_argument("--scheduler", default=None, help="scheduler address or scheduler file of a running cluster")
    parser.add_argument("--workers", type=int, default=2, help="LocalCluster workers when no cluster is given")
    parser.add_argument("--slurm", type=int, default=0, metavar="JOBS",
                        help="start a dask-jobqueue SLURMCluster with this many jobs (needs dask-jobqueue)")
    parser.add_argument("--slurm-cores", type=int, default=4, help="cores (= worker processes) per SLURM job")
    parser.add_argument("--slurm-memory", default="16GiB", help="memory per SLURM job")
    args = parser.parse_args(argv)

    from rifs_xr.errors import RifsError
    from rifs_xr.survey import galaxy_table_from_tng, plan_survey, run_survey, seeing_from_drpall

    try:
        galaxies = galaxy_table_from_tng(args.tng_dir)
        seeing = seeing_from_drpall(args.drpall) if args.drpall else None
        plan = plan_survey(galaxies, samples=tuple(args.samples.split(",")), seed=args.seed, seeing=seeing)
    except RifsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{len(galaxies)} galaxy sightlines -> {len(plan)} observations; designs:"
          f" {plan['design'].value_counts().to_dict()}")

    client = args.scheduler
    cluster = None
    if args.slurm:
        from dask.distributed import Client
        from dask_jobqueue import SLURMCluster  # optional: pip install dask-jobqueue

        cluster = SLURMCluster(cores=args.slurm_cores, processes=args.slurm_cores, memory=args.slurm_memory)
        cluster.scale(jobs=args.slurm)
        client = Client(cluster)
    try:
        result = run_survey(plan, args.out, client=client, n_workers=args.workers)
    except RifsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    finally:
        if cluster is not None:
            client.close()
            cluster.close()
    print(result)
    return 0 if result.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
