"""Running a survey plan on dask.distributed, into one resumable Zarr store.

:func:`run_survey` observes every row of a plan (:func:`~rifs_xr.survey.plan.plan_survey`)
with one ``dask.distributed`` task per observation and writes one group per
observation into a survey store (layout in :mod:`rifs_xr.survey.store`).

How it runs
-----------
* **Engine** (:mod:`rifs_xr.survey.cluster`).  With no ``client`` a :class:`distributed.LocalCluster` is
  started (``n_workers`` processes of ``threads_per_worker`` threads and
  ``memory_limit`` each, so the memory of every worker is bounded: dask
  pauses a worker at 80% of it and restarts it at 95%) and closed at the end.
  Any other cluster works the same way: pass a :class:`distributed.Client`,
  a cluster object (e.g. ``dask_jobqueue.SLURMCluster``), a scheduler address
  (``"tcp://host:8786"``) or a scheduler file.  ``client="synchronous"``
  runs every observation in this process, one after the other (reference
  runs, debugging).
* **Tasks.**  One task per observation; it carries its plan row and the
  :class:`ObservingOptions` (a few kB), never a cube: workers read their
  input from the store's ``inputs/`` group (:mod:`rifs_xr.survey.inputs`; cubes handed over in memory,
  e.g. synthetic galaxies, are written there once, before any task runs)
  or from the source file named in the plan (TNG FITS files on a shared
  filesystem).  So nothing large is embedded in the graph or needs
  scattering.  Inside a task the chain runs with the synchronous dask
  scheduler: a task never submits work back to the cluster, and its
  products are bit-identical to a synchronous run.
* **Writes.**  A task writes only its own group ``obs/<obs_id>``: it clears
  the group and writes its attempt counter, computes ``rss``, ``cube`` and
  ``truth`` (the ideal moments of the input, :func:`rifs_xr.moments`)
  together and encodes the whole group in memory
  (:func:`rifs_xr.io.stage_observation`: the bytes a streaming write would
  store), then writes every key once, in one batch, the group's own
  ``zarr.json`` -- its consolidated metadata, the completion mark and the
  chunk manifest -- last (:func:`rifs_xr.io.write_staged`).  Products too big
  to stage (:data:`rifs_xr.io.zarr_stage.STAGE_BYTES`) are streamed
  (:func:`rifs_xr.io.write_observation`), their manifest recorded after the
  mark.  The store's metadata are consolidated once, at the end of a run.
* **Failures.**  A failing task is retried ``retries`` times; a task lost
  with its worker (killed, out of memory) is rescheduled by dask.  An
  observation that still fails is recorded as ``"failed"`` with its error
  in its group and the run goes on; :attr:`SurveyResult.failures` lists them.
* **Resuming.**  The store records its plan (``plan`` group and the plan
  fingerprint).  Running the same plan again skips complete observations
  (mark + manifest + every chunk present + same plan row) and redoes every
  other one, so an interrupted or damaged survey is completed by running it
  again, never duplicated.  A different plan is refused (:class:`StoreError`)
  unless ``overwrite=True``.
* **Locking** (:mod:`rifs_xr.survey.lock`).  A run holds ``<store>/.rifs.lock`` (created atomically:
  pid, host, start time) from its first write to its end; a second run on
  the same store is refused (:class:`StoreError`), and a lock whose process
  is gone (same host, pid not alive) is stale and taken over.  On object
  storage (``s3://...``) the lock is an object created conditionally, with a
  lease the run renews; a run whose lock was taken over stops before its
  next observation.  Every
  observation group counts its writes in ``rifs_attempts`` (kept across
  reruns); a rerun observes the never-tried observations first, so one
  interrupted write after another never hits the same observation twice in
  a row while others remain.
* **Progress** (:mod:`rifs_xr.survey.progress`).  Completed / failed / remaining, rate (observations per
  minute) and ETA, printed to stderr or handed to a callback.

An interrupt (Ctrl-C, or an exception raised by a progress callback)
cancels the queued observations and waits for the running ones to finish
(a second interrupt stops waiting), so that a rerun never races with them.
"""

from __future__ import annotations

import json
import math
import os
import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import dask
import numpy as np
import pandas as pd
import xarray as xr
import zarr

from .. import __version__
from .._conventions import plain
from .._validate import positive_int
from ..designs import IFUDesign
from ..errors import ValidationError
from ..moments import moments
from ..spectra import synthesize_spectra
from ..observe import observe
from ..io import stage_observation, write_observation, write_staged
from ..io.storage import is_url
from ..io.zarr_stage import group_document
from .catalogue import Catalogue, rebuild_catalogue
from .config import CONFIG_ATTR, SurveyConfig
from .cluster import check_client, connect, count_workers, wait_for_running
from .design_rule import design_order
from .exposure_plan import exposure_conditions, row_refraction
from .drp_ready import drp_ready_options
from .inputs import check_sources, load_source, prepare_inputs, rotate_cube, write_inputs
from ..config.observing import ObservingConfig
from .options import ObservingOptions
from .plan import plan_from_records, plan_to_records, row_fingerprint
from .progress import ProgressReporter, format_duration
from .store import (
    ATTEMPTS_ATTR,
    ROW_ATTR,
    ROW_FINGERPRINT_ATTR,
    acquire_lock,
    check_store,
    consolidate_store,
    init_store,
    manifest_attrs,
    obs_group,
    open_store,
    record_chunk_manifest,
    record_failure,
    release_lock,
    row_status,
    write_attempts,
)

__all__ = ["SurveyResult", "run_survey", "observe_row"]


# ----------------------------------------------------------------------------
# one observation
# ----------------------------------------------------------------------------


def _row_effects(row: Mapping[str, Any], conditions: Any, cube: xr.Dataset) -> dict[str, Any]:
    """The plan row's drawn exposure conditions and refraction, as observe() keywords (only those the row has:
    the survey's configuration gives the rest)."""
    out: dict[str, Any] = {}
    if conditions is not None:
        out["exposure_conditions"] = conditions
    refraction = row_refraction(row) if cube.attrs.get("channel_type") == "wavelength" else None
    if refraction is not None:
        out["refraction"] = refraction
    return out


def _design_for(row: Mapping[str, Any]) -> Any:
    return IFUDesign.preset(str(row["design"])).rotated(float(row["bundle_rotation_deg"]))


def observe_row(row: Mapping[str, Any], cube: xr.Dataset, options: ObservingOptions | None = None) -> tuple[Any, Any]:
    """Observe one plan row: rotate the cube, observe it with the row's design, redshift, seeing and seed.

    The cube is rotated by ``row["cube_rotation_deg"]`` (:func:`rotate_cube`);
    the design is the row's preset (``IFUDesign.preset(row["design"])``)
    rotated by ``row["bundle_rotation_deg"]`` (its dithers repeated and each
    exposure's conditions, and for wavelength cubes its refraction, when the
    plan drew them, ``plan_survey(..., exposures=)``); then :func:`rifs_xr.observe` with ``redshift``,
    ``seeing_fwhm_arcsec`` and ``seed`` of the row.

    Parameters
    ----------
    row : mapping
        One plan row (see :data:`~rifs_xr.survey.plan.PLAN_COLUMNS`).
    cube : xarray.Dataset
        The unrotated input cube of the row's ``source``.
    options : ObservingOptions, optional

    Returns
    -------
    (Observation, xarray.Dataset or None)
        The lazy observation (its attrs gain ``obs_id``, ``galaxy_id``,
        ``sample``, ``sightline``, rotations), and the ideal moments of the
        rotated input (None unless it is a velocity cube).

    Examples
    --------
    >>> from rifs_xr.synthetic import exponential_disc
    >>> from rifs_xr.survey import plan_survey
    >>> g = exponential_disc(n_pixels=30, vlim_kms=200.0, delv_kms=20.0, galaxy_id="d")
    >>> row = plan_survey([{"galaxy_id": "d", "r_eff_kpc": g.r_half_kpc}], seed=0).iloc[0].to_dict()
    >>> obs, truth = observe_row(row, g.to_dataset())
    >>> obs.cube.attrs["obs_id"], obs.rss.sizes["fibre"] > 0, sorted(truth.data_vars)
    ('d-s0-primary', True, ['dispersion', 'surface_density', 'velocity'])
    """
    options = _check_options(options)
    missing = [c for c in ("obs_id", "design", "redshift", "seeing_fwhm_arcsec", "seed", "bundle_rotation_deg",
                           "cube_rotation_deg") if c not in row]
    if missing:
        raise ValidationError(f"the plan row lacks {missing}; give a row of plan_survey(...)")
    rotated = rotate_cube(cube, row["cube_rotation_deg"])
    truth = moments(rotated) if rotated.attrs.get("channel_type") == "velocity" else None
    template = getattr(options, "template", None)  # the survey's spectral synthesis (ObservingOptions)
    if template is not None:
        rotated = synthesize_spectra(rotated, template.read(), redshift=float(row["redshift"]))
    design, conditions = exposure_conditions(row, _design_for(row))  # (design, None) without per-exposure columns
    obs = observe(  # every option from the config ("auto" reconstruction: the design's instrument record)
        rotated, design=design, redshift=float(row["redshift"]), seeing=float(row["seeing_fwhm_arcsec"]),
        seed=int(row["seed"]), config=options, **_row_effects(row, conditions, rotated),
    )
    tags = {k: plain(row[k]) for k in ("obs_id", "galaxy_id", "sample", "sightline", "cube_rotation_deg",
                                        "bundle_rotation_deg") if k in row}
    obs.rss.attrs.update(tags)
    obs.cube.attrs.update(tags)
    return obs, truth


def _row_attrs(row: dict[str, Any], fingerprint: str, obs: Any, options: ObservingOptions,
               elapsed_s: float) -> dict[str, Any]:
    cube_attrs = obs.cube.attrs
    return {
        "rifs_product": "observation",
        ROW_ATTR: json.dumps({k: plain(v) for k, v in row.items()}),
        ROW_FINGERPRINT_ATTR: fingerprint,
        "obs_id": row["obs_id"],
        "galaxy_id": row.get("galaxy_id"),
        "sample": row.get("sample"),
        "sightline": plain(row.get("sightline")),
        "design": row.get("design"),
        "redshift": float(row["redshift"]),
        "seeing_fwhm_arcsec": float(row["seeing_fwhm_arcsec"]),
        "rifs_n_fibres": int(obs.rss.sizes["fibre"]),
        "rifs_n_exposures": int(cube_attrs.get("design_n_exposures", -1)),
        "rifs_n_channel": int(obs.cube.sizes["channel"]),
        "rifs_cube_ny": int(obs.cube.sizes["y"]),
        "rifs_cube_nx": int(obs.cube.sizes["x"]),
        "rifs_spaxel_arcsec": float(cube_attrs.get("spaxel_arcsec", math.nan)),
        "rifs_options": json.dumps(options.describe()),
        "rifs_observe_s": round(float(elapsed_s), 4),
        "rifs_xr_version": __version__,
    }


def _observe_task(row: dict[str, Any], store: Any, options: ObservingOptions) -> dict[str, Any]:
    """Observe one plan row and write its group (runs on a worker, or locally).

    The group is cleared and its attempt counter written first; then the observation is computed and
    encoded in memory (:func:`rifs_xr.io.stage_observation`) and its keys written in one batch, the
    group's document -- attributes, completion mark and chunk manifest -- last.  Products too big to
    stage are streamed (:func:`rifs_xr.io.write_observation`) and their manifest recorded after.
    """
    t0 = time.perf_counter()
    loc = open_store(store)
    obs_id = row["obs_id"]
    group = obs_group(obs_id)
    status, _, previous = row_status(loc, row, check_chunks=True)
    if status == "complete":  # e.g. a rerun of a task whose worker died after writing
        return {"obs_id": obs_id, "status": "skipped", "elapsed_s": time.perf_counter() - t0}
    attempts = write_attempts(previous) + 1  # writes of this group so far, this one included (kept across reruns)
    # clear leftovers of any earlier attempt; the attempt counter is the new group's first attribute
    loc.rmtree(group)
    loc.put(f"{group}/zarr.json", group_document({ATTEMPTS_ATTR: attempts}))
    with dask.config.set(scheduler="synchronous"):
        cube = load_source(loc, row["source"], chunks=options.chunks)
        obs, truth = observe_row(row, cube, options)
        extra = None if truth is None else {"truth": truth}
        attrs = {**_row_attrs(row, row_fingerprint(row), obs, options, time.perf_counter() - t0),
                 ATTEMPTS_ATTR: attempts}
        staged = stage_observation(obs, extra=extra, attrs=attrs, final=manifest_attrs)
        if staged is not None:
            write_staged(loc, group, staged)  # the group counts as complete from its last write on
        else:
            write_observation(obs, loc, group=group, overwrite=True, extra=extra, attrs=attrs, progress=False)
            record_chunk_manifest(loc, group)  # the group counts as complete from here on
    return {"obs_id": obs_id, "status": "written", "elapsed_s": time.perf_counter() - t0}


# ----------------------------------------------------------------------------
# results
# ----------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class SurveyResult:
    """What a :func:`run_survey` call did.

    Attributes
    ----------
    store : str
        The survey store (absolute path, or its URL).
    n_planned, n_written, n_skipped, n_failed : int
        Observations in the plan, written by this run, already complete, failed.
    failures : dict of str to str
        Error message of every failed observation.
    elapsed_s : float
        Wall-clock seconds of the whole call (preparing, observing, cataloguing).
    observe_s : float
        Seconds from the first submitted task (once the cluster is up) to the last finished one.
    rate_per_min : float
        Observations written per minute of ``observe_s``.
    n_workers : int
        Workers of the cluster (1 for a synchronous run, 0 when there was nothing to observe).
    catalogue : Catalogue
        The rebuilt catalogue.

    Examples
    --------
    >>> import tempfile
    >>> from rifs_xr.survey import demo_survey
    >>> galaxies, plan = demo_survey(n_galaxies=1, sightlines=1, samples=("primary",), n_pixels=24,
    ...                              vlim_kms=200, delv_kms=20)
    >>> result = run_survey(plan, tempfile.mkdtemp() + "/s.zarr", galaxies=galaxies, client="synchronous",
    ...                     progress=False)
    >>> result.ok, result.n_written
    (True, 1)
    """

    store: str
    n_planned: int
    n_written: int
    n_skipped: int
    n_failed: int
    failures: dict[str, str]
    elapsed_s: float
    observe_s: float
    rate_per_min: float
    n_workers: int
    catalogue: Catalogue = field(repr=False)

    @property
    def ok(self) -> bool:
        """True when every planned observation is complete."""
        return bool((self.catalogue.table["status"] == "complete").all())

    def __str__(self) -> str:
        speed = (f" ({self.rate_per_min:.1f} obs/min on {self.n_workers} worker(s))" if self.n_written
                 else " (nothing to observe)" if not self.n_workers else "")
        text = (f"{self.n_written} written, {self.n_skipped} skipped, {self.n_failed} failed of {self.n_planned}"
                f" in {format_duration(self.elapsed_s)}{speed} -> {self.store}")
        if self.failures:
            text += "\n" + "\n".join(f"  failed {k}: {v}" for k, v in self.failures.items())
        return text


# ----------------------------------------------------------------------------
# running the tasks
# ----------------------------------------------------------------------------


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _run_local(todo: list[dict], path: Any, options: ObservingOptions, retries: int, progress: ProgressReporter,
               failures: dict[str, str], guard: Any = None) -> None:
    for row in todo:
        if guard is not None:
            guard()  # the store's lock is still this run's
        error: BaseException | None = None
        result = None
        for _attempt in range(retries + 1):
            try:
                result = _observe_task(row, path, options)
                error = None
                break
            except Exception as exc:  # one observation's failure does not stop the survey
                error = exc
        if error is not None:
            failures[row["obs_id"]] = _error_text(error)
            failures[row["obs_id"]] = record_failure(path, row["obs_id"], failures[row["obs_id"]])
            progress.update(failed=1, obs_id=row["obs_id"])
        else:
            progress.update(written=int(result["status"] == "written"), obs_id=row["obs_id"])
            if result["status"] == "skipped":
                progress.skipped += 1


def _run_distributed(todo: list[dict], path: Any, options: ObservingOptions, retries: int, progress: ProgressReporter,
                     failures: dict[str, str], client: Any, guard: Any = None) -> None:
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futures = []
    owner = {}
    try:
        for row in todo:
            fut = client.submit(_observe_task, row, path, options, key=f"rifs-observe-{row['obs_id']}-{token}",
                                retries=retries, pure=False)
            futures.append(fut)
            owner[fut.key] = row["obs_id"]
        for fut in as_completed(futures, loop=client.loop):
            obs_id = owner[fut.key]
            if fut.status not in ("finished", "error", "cancelled"):
                # its result was lost with a killed worker after it finished (the scheduler recomputes
                # it): wait for the recomputation instead of reporting a failure
                try:
                    fut.result()
                except Exception:  # noqa: S110 (its error is handled below, from its final status)
                    pass
            if fut.status == "finished":
                result = fut.result()
                if result["status"] == "skipped":
                    progress.skipped += 1
                progress.update(written=int(result["status"] == "written"), obs_id=obs_id)
            else:
                try:
                    exc = fut.exception()
                except BaseException as err:  # a cancelled future (e.g. the scheduler went away)
                    exc = err
                failures[obs_id] = _error_text(exc) if exc is not None else f"task {fut.status}"
                failures[obs_id] = record_failure(path, obs_id, failures[obs_id])
                progress.update(failed=1, obs_id=obs_id)
            fut.release()
            if guard is not None:
                guard()  # the store's lock is still this run's
    except BaseException:
        client.cancel(futures)
        wait_for_running(client, token, progress)
        raise


# ----------------------------------------------------------------------------
# the entry point
# ----------------------------------------------------------------------------


def _check_options(options: ObservingConfig | None) -> ObservingConfig:
    options = ObservingOptions() if options is None else options
    if not isinstance(options, ObservingConfig):
        raise ValidationError(f"options must be an ObservingOptions (an rifs_xr.ObservingConfig), got"
                              f" {type(options).__name__}")
    return options


def _check_retries(retries: Any) -> int:
    if isinstance(retries, bool) or not isinstance(retries, (int, np.integer)) or retries < 0:
        raise ValidationError(f"retries must be an integer >= 0, got {retries!r}")
    return int(retries)


def _as_plan(plan: Any) -> pd.DataFrame:
    if not isinstance(plan, pd.DataFrame):
        raise ValidationError(f"plan must be a DataFrame from plan_survey, got {type(plan).__name__}")
    attrs = dict(plan.attrs)
    out = plan_from_records(plan)
    out.attrs = attrs
    return out


def run_survey(
    plan: pd.DataFrame, store: Any, *, galaxies: Any = None, client: Any = None, n_workers: int = 2,
    threads_per_worker: int = 1, processes: bool = True, memory_limit: Any = "4GiB", retries: int = 2,
    overwrite: bool = False, options: ObservingOptions | None = None, progress: Any = True, consolidate: bool = True,
    config: SurveyConfig | None = None, manga_fits: Any = False, storage_options: Any = None,
) -> SurveyResult:
    """Observe every row of a plan on a dask.distributed cluster, into one resumable Zarr store.

    Parameters
    ----------
    plan : pandas.DataFrame
        From :func:`~rifs_xr.survey.plan.plan_survey`.
    store : str, path-like or fsspec URL
        Directory of the survey store (created if needed; see :mod:`rifs_xr.survey.store` for the layout), or a URL
        such as ``s3://bucket/survey.zarr`` (any fsspec filesystem).
    galaxies : list of SyntheticGalaxy or dict, optional
        Cubes for sources that are not files: a list of :class:`~rifs_xr.synthetic.SyntheticGalaxy` (keyed by
        ``galaxy_id``, the source of :func:`~rifs_xr.survey.plan.galaxy_table_from_synthetic`) or a dict ``{source:
        SyntheticGalaxy or cube Dataset}``.  They are written once to the store's ``inputs/`` group, so a rerun
        needs them no more.
    client : None, "synchronous", Client, cluster, address or scheduler file
        The engine (see the module notes).  None: a LocalCluster of ``n_workers`` is started and closed again.
    n_workers, threads_per_worker : int
        Size of the embedded LocalCluster (ignored for other clients).
    processes : bool
        LocalCluster workers are processes (default; no GIL contention) or threads.
    memory_limit : str or int
        Memory bound of each LocalCluster worker (dask's ``memory_limit``, e.g. ``"4GiB"``).
    retries : int
        Retries of a failing observation (>= 0).
    overwrite : bool
        Replace a store that holds another plan (or another Zarr store) instead of refusing.
    options : ObservingOptions or ObservingConfig, optional
        How every observation is made (every :func:`rifs_xr.observe` option: LSF, noise, reconstruction, grid,
        cosmology, overlap, outside, ...); default ``ObservingOptions()`` (observe's defaults, ``outside="mask"``).
    progress : bool, callable or text stream
        True: a progress line on stderr at most every second; a callable gets a :class:`SurveyProgress` after every
        observation (an exception it raises interrupts the run); False: silent.
    consolidate : bool
        Consolidate the store's metadata at the end (once).
    config : SurveyConfig, optional
        The resolved configuration of this run, recorded (JSON) in the store's root attribute ``rifs_config``.
    manga_fits : bool or path-like
        Also export the complete observations as MaNGA DRP files (:func:`~.export.export_manga`) here or (True)
        to ``<store>_manga``; "auto" reconstruction is then the DRP's (:func:`~.drp_ready.drp_ready_options`).
    storage_options : dict or JSON str, optional
        fsspec options of a URL store (``endpoint_url``, ``anon``, ``key``/``secret``, ...), on top of the
        fsspec/boto environment (``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``, ``FSSPEC_S3_*``).

    Returns
    -------
    SurveyResult
        Counts, failures, timings and the rebuilt catalogue.

    Raises
    ------
    ValidationError
        Invalid plan, options, client or galaxies, or a source that cannot be found -- before anything is written.
    StoreError
        The store holds another plan (or other inputs), or is not a survey store -- before anything is written; or
        another live run holds the store's lock (``<store>/.rifs.lock``).

    Notes
    -----
    File sources must be paths every worker can read (absolute paths on a shared filesystem; ``rifs survey`` makes
    table paths absolute).  A script that starts the embedded LocalCluster (worker processes are spawned) must guard
    its entry point with ``if __name__ == "__main__":``.

    Examples
    --------
    >>> from rifs_xr.synthetic import galaxy_sample
    >>> from rifs_xr.survey import galaxy_table_from_synthetic, plan_survey
    >>> gals = galaxy_sample(8, seed=1, n_pixels=40, vlim_kms=500.0, delv_kms=4.0)
    >>> plan = plan_survey(galaxy_table_from_synthetic(gals, sightlines=4), seed=1)
    >>> result = run_survey(plan, "demo.zarr", galaxies=gals, n_workers=2)  # doctest: +SKIP
    >>> result.catalogue.where(design="N127").table[["obs_id", "redshift", "status"]]  # doctest: +SKIP
    """
    t_start = time.perf_counter()
    plan = _as_plan(plan)
    loc = open_store(store, storage_options)
    path = loc.url
    options = _check_options(options)
    retries = _check_retries(retries)
    n_workers = positive_int("n_workers", n_workers)
    threads_per_worker = positive_int("threads_per_worker", threads_per_worker)
    check_client(client)
    _check_config(config)
    manga_dir, options = _manga_directory(path, manga_fits, options), drp_ready_options(options, plan, loc, overwrite, manga_fits)
    reporter = ProgressReporter(len(plan), 0, progress)
    inputs = prepare_inputs(galaxies, plan)
    mode = check_store(loc, plan, options=options, overwrite=overwrite)
    digests = check_sources(loc, plan, inputs, mode)

    # ---- nothing has been written before this line ----
    created = loc.is_local and not os.path.lexists(path)
    try:
        lock = acquire_lock(loc)
    except BaseException:
        if created and os.path.isdir(path) and not os.listdir(path):
            os.rmdir(path)
        raise
    try:
        result = _run_locked(plan, loc, mode, options, inputs, digests, client, n_workers, threads_per_worker,
                             processes, memory_limit, retries, reporter, consolidate, t_start,
                             getattr(lock, "check", None), config)
    finally:
        release_lock(loc, lock)
    _export_after(loc, manga_dir, client, reporter)
    return result


def _check_config(config: Any) -> None:
    if config is not None and not isinstance(config, SurveyConfig):
        raise ValidationError(f"config must be a SurveyConfig or None, got {type(config).__name__}")


def _manga_directory(path: str, manga_fits: Any, options: ObservingOptions) -> str | None:
    """Where run_survey(manga_fits=...) exports to (None: no export), validated before anything is written."""
    if manga_fits is None or manga_fits is False:
        return None
    if options.noise is None:
        raise ValidationError(
            "manga_fits needs noise: MaNGA files carry IVAR and the DAP fits with it, and the survey's options"
            " have noise=None; give ObservingOptions(noise=Noise(...)) or noise={kind = \"photon\", ...}"
        )
    if manga_fits is True:
        if is_url(path):
            raise ValidationError(f"manga_fits=True exports next to the store, which is a URL ({path!r}):"
                                  " give a local directory, manga_fits='redux'")
        return os.path.splitext(path)[0] + "_manga"
    if not isinstance(manga_fits, (str, os.PathLike)):
        raise ValidationError(f"manga_fits must be True/False or a directory, got {type(manga_fits).__name__}")
    return os.fspath(manga_fits)


def _export_after(loc: Any, directory: str | None, client: Any, reporter: ProgressReporter) -> None:
    if directory is None:
        return
    from .export import export_manga  # noqa: PLC0415 (export imports observe_row: tests/test_architecture.py)

    store = loc.url if loc.is_local else loc
    reporter.note(str(export_manga(store, directory, client=client if hasattr(client, "submit") else "synchronous")))


def _run_locked(plan: pd.DataFrame, path: Any, mode: str, options: ObservingOptions, inputs: Any, digests: Any,
                client: Any, n_workers: int, threads_per_worker: int, processes: bool, memory_limit: Any,
                retries: int, reporter: ProgressReporter, consolidate: bool, t_start: float,
                guard: Any = None, config: SurveyConfig | None = None) -> SurveyResult:
    init_store(path, plan, mode, options)
    if config is not None:  # the resolved configuration of this run (rifs show STORE prints it)
        zarr.open_group(path.zarr_store(), mode="r+", use_consolidated=False).attrs[CONFIG_ATTR] = config.to_json()
    write_inputs(path, inputs, digests)
    rows = plan_to_records(plan)
    todo = []
    tried = {}
    for row in rows:
        status, _, attrs = row_status(path, row, check_chunks=True)
        if status != "complete":
            todo.append(row)
            tried[row["obs_id"]] = write_attempts(attrs)
    # never-tried observations first (one interrupted again and again does not hold the others back), then the
    # biggest bundles first (a shorter tail)
    todo.sort(key=lambda r: (tried[r["obs_id"]], design_order(r["design"])))  # most fibre spectra first
    reporter.skipped = len(rows) - len(todo)
    reporter.note(f"{len(rows)} observations planned, {reporter.skipped} already complete, {len(todo)} to observe"
                  f" -> {path}")
    failures: dict[str, str] = {}
    workers = 1 if todo else 0
    t_observe = time.perf_counter()
    reporter.t0 = t_observe
    if todo:
        if client == "synchronous":
            _run_local(todo, path, options, retries, reporter, failures, guard)
        else:
            engine, owned = connect(client, n_workers, threads_per_worker, processes, memory_limit)
            try:
                t_observe = reporter.t0 = time.perf_counter()  # the clock starts once the cluster is up
                workers = count_workers(engine)
                reporter.note(f"cluster: {workers} worker(s) at {engine.scheduler.address}")
                _run_distributed(todo, path, options, retries, reporter, failures, engine, guard)
            finally:
                for thing in owned:
                    try:
                        thing.close()
                    except Exception:  # closing is best effort
                        pass
    observe_s = time.perf_counter() - t_observe
    catalogue = rebuild_catalogue(path, write=True)
    if consolidate:
        consolidate_store(path)
    written = reporter.completed
    result = SurveyResult(
        store=path.url, n_planned=len(rows), n_written=written, n_skipped=reporter.skipped, n_failed=len(failures),
        failures=failures, elapsed_s=time.perf_counter() - t_start, observe_s=observe_s,
        rate_per_min=60.0 * written / observe_s if observe_s > 0 and written else 0.0, n_workers=workers,
        catalogue=catalogue,
    )
    reporter.note(str(result))
    return result
