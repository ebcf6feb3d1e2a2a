"""The ``rifs`` command line: observe one cube, run a survey, browse, plot and verify a survey store.

::

    rifs observe CUBE --design N127 --redshift 0.03 --seeing 1.5 --out OUT.zarr
    rifs survey --demo --out demo.zarr --png-dir demo_png
    rifs survey --config survey.toml [--FIELD VALUE ...]   (every configuration field is a flag)
    rifs survey GALAXIES --out survey.zarr [--scheduler ADDRESS_OR_FILE] [--workers N]
    rifs catalogue STORE [--where design=N127 --where sample=secondary] [--format table|ecsv|csv|votable|fits]
    rifs show STORE                  (the survey's resolved configuration, TOML)
    rifs show STORE OBS_ID --png FILE
    rifs verify STORE
    rifs designs [NAME...] [--png FILE] [--instrument MY_IFU.toml]
    rifs export STORE --manga DIR [--drpver v3_1_1] [--obs OBS_ID ...] [--overwrite]

Bad input (a missing file, an unknown design, a store holding another plan,
...) is a usage error (exit status 2) reported before anything is written;
failed observations or a failed verification exit with status 1.
"""

from __future__ import annotations

import io
import os
import re
import socket
import sys
from typing import Any

import click
import numpy as np
import pandas as pd
from astropy.table import Table

from . import __version__
from .io import open_cube
from .designs import IFUDesign, register_instrument
from .designs.gallery import design_table, plot_designs
from .errors import RifsError
from .moments import moments
from .observe import observe as run_observe
from .io import is_complete, write_observation
from .cli_flags import collect_flags, config_flags
from .survey.catalogue import open_catalogue
from .survey.config import SurveyConfig, stored_config
from .survey.configured import run_configured_survey
from .survey.options import ObservingOptions
from .survey.export import DEFAULT_DRPVER, export_manga
from .io.storage import is_url
from .survey.store import check_store, is_survey_store, node_attrs, open_store, record_chunk_manifest
from .survey.verify import verify_observation, verify_survey

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
_SUMMARY_COLUMNS = ("obs_id", "kind", "sample", "design", "redshift", "seeing_fwhm_arcsec", "r_ifu_over_r_eff",
                    "n_fibres", "status")


_STORAGE_HELP = ("fsspec storage options of a URL store as JSON, e.g. '{\"endpoint_url\": \"http://host:9000\"}'"
                 " (default: the fsspec/boto environment: AWS_ENDPOINT_URL, AWS_ACCESS_KEY_ID, FSSPEC_S3_*).")


class _StoreParam(click.ParamType):
    """A store argument: an fsspec URL (``s3://...``, taken as is) or an existing directory."""

    name = "STORE"

    def convert(self, value: Any, param: Any, ctx: Any) -> str:
        text = os.fspath(value)
        if is_url(text):
            return text
        return click.Path(exists=True, file_okay=False, path_type=str).convert(text, param, ctx)


_STORE = _StoreParam()


def _usage(message: str, ctx: click.Context | None = None) -> click.UsageError:
    return click.UsageError(message, ctx or click.get_current_context(silent=True))


def _save_plot(make_figure: Any, png: str, dpi: int) -> None:
    """Make a figure (a RifsError becomes a usage error), save it to ``png`` and say so."""
    try:
        fig = make_figure()
    except RifsError as exc:
        raise _usage(str(exc)) from None
    fig.savefig(png, dpi=dpi)
    click.echo(f"wrote {png}")


@click.group(name="rifs", context_settings=CONTEXT)
@click.version_option(__version__, "--version", prog_name="rifs")
def main() -> None:
    """rifs: forward-model simulated galaxy cubes into fibre-IFU survey data (MaNGA, SAMI).

    Run `rifs COMMAND --help` for the options of each command.
    """


# ----------------------------------------------------------------------------
# rifs observe
# ----------------------------------------------------------------------------


def _parse_lsf(text: str) -> Any:
    value = text.strip().lower()
    if value == "auto":
        return "auto"
    if value in ("none", "off", "0"):
        return None
    try:
        sigma = float(value)
    except ValueError:
        raise click.BadParameter(f"{text!r} is not 'auto', 'none' or a sigma in km/s", param_hint="--lsf") from None
    if not sigma > 0:
        raise click.BadParameter(f"the LSF sigma must be > 0 km/s, got {text!r}", param_hint="--lsf")
    return sigma


@main.command(context_settings=CONTEXT)
@click.argument("cube", type=click.Path(exists=True, path_type=str))
@click.option("--design", required=True, metavar="NAME",
              help="IFU design: a MaNGA bundle N7 ... N127, SAMI, Hector H37 ... H169, PPak (CALIFA), LIFU (WEAVE);"
                   " `rifs designs` lists them.")
@click.option("--redshift", type=float, required=True, help="Source redshift (> 0).")
@click.option("--seeing", type=float, default=1.5, show_default=True,
              help="Seeing FWHM in arcsec at 5400 A (MaNGA double Gaussian); 0 for none.")
@click.option("--out", required=True, type=click.Path(path_type=str), help="Output Zarr store (a directory).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the observation's random draws.")
@click.option("--rotation", type=float, default=0.0, show_default=True,
              help="Bundle rotation on the sky, degrees counter-clockwise.")
@click.option("--lsf", default="auto", show_default=True,
              help="Target line-spread function (only what the data lack is applied): 'auto' (MaNGA: 74 km/s on LOSVD cubes, the median R(lambda) on wavelength cubes; SAMI: AAOmega), 'none' or a sigma in km/s.")
@click.option("--reconstruction", type=click.Choice(["auto", "shepard", "drizzle"]), default="auto",
              show_default=True, help="Cube reconstruction; auto: the instrument's (Shepard for MaNGA, drizzle for"
                                      " SAMI and Hector).")
@click.option("--outside", type=click.Choice(["raise", "mask"]), default="raise", show_default=True,
              help="Fibres entirely outside the cube: refuse, or mask them.")
@click.option("--overwrite", is_flag=True, help="Replace an existing observation at --out.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar, no summary.")
def observe(cube: str, design: str, redshift: float, seeing: float, out: str, seed: int, rotation: float,
            lsf: str, reconstruction: str, outside: str, overwrite: bool, quiet: bool) -> None:
    """Observe one cube (TNG LOSVD FITS, FITS, netCDF or Zarr) and write OUT.zarr.

    The store holds `rss`, `cube` and (for velocity cubes) `truth`, the ideal
    moment maps of the input.

    Example: rifs observe galaxy.fits --design N127 --redshift 0.03 --seeing 1.5 --out obs.zarr
    """
    try:
        ifu = IFUDesign.preset(design)
    except RifsError as exc:
        raise click.BadParameter(str(exc), param_hint="--design") from None
    if seeing < 0:
        raise click.BadParameter(f"the seeing FWHM must be >= 0 arcsec, got {seeing}", param_hint="--seeing")
    lsf_value = _parse_lsf(lsf)
    if os.path.exists(out):
        if not os.path.isdir(out):
            raise _usage(f"--out {out!r} exists and is not a directory; give a new path such as obs.zarr")
        if is_complete(out) and not overwrite:
            raise _usage(f"--out {out!r} already holds a complete observation; pass --overwrite to replace it")
    try:
        data = open_cube(cube)
        if rotation:
            ifu = ifu.rotated(rotation)
        obs = run_observe(data, design=ifu, redshift=redshift, seeing=seeing if seeing > 0 else None,
                          lsf=lsf_value, reconstruction=reconstruction, seed=seed, outside=outside)
        truth = moments(data) if data.attrs.get("channel_type") == "velocity" else None
    except RifsError as exc:
        raise _usage(str(exc)) from None
    try:
        where = write_observation(obs, out, overwrite=overwrite, extra=None if truth is None else {"truth": truth},
                                  progress=not quiet)
        record_chunk_manifest(out, "")
    except RifsError as exc:
        raise click.ClickException(str(exc)) from None
    if not quiet:
        click.echo(f"wrote {where}: rss {dict(obs.rss.sizes)}, cube {dict(obs.cube.sizes)}"
                   f"{', truth' if truth is not None else ''}")


# ----------------------------------------------------------------------------
# rifs survey
# ----------------------------------------------------------------------------


def _print_catalogue(table: Any, *, limit: int = 200) -> None:
    columns = [c for c in _SUMMARY_COLUMNS if c in table.columns]
    with pd.option_context("display.max_rows", limit, "display.width", 140, "display.float_format", "{:.4g}".format):
        if len(table) > limit:
            click.echo(table[columns].head(limit // 2).to_string(index=False))
            click.echo(f"... {len(table) - limit // 2} more rows: see `rifs catalogue STORE`")
        else:
            click.echo(table[columns].to_string(index=False))
    counts = table["status"].value_counts().to_dict()
    click.echo("status: " + ", ".join(f"{k} {v}" for k, v in counts.items()) + "; designs: "
               + ", ".join(f"{k} {v}" for k, v in table["design"].value_counts().sort_index().items()))


def _write_pngs(catalogue: Any, png_dir: str, quiet: bool) -> list[str]:
    os.makedirs(png_dir, exist_ok=True)
    written = []
    table = catalogue.table
    for galaxy_id, rows in table.groupby("galaxy_id", sort=False):
        done = rows[rows["status"] == "complete"]
        if done.empty:
            continue
        obs_id = done.iloc[0]["obs_id"]
        name = os.path.join(png_dir, f"{galaxy_id}.png")
        fig = catalogue.plot(obs_id)
        fig.savefig(name, dpi=110)
        written.append(name)
    if not quiet and written:
        click.echo(f"wrote {len(written)} figure(s) to {png_dir}/ (ideal vs observed moment maps, one per galaxy)")
    return written


def _connect_scheduler(scheduler: str) -> Any:
    """A Client of an existing cluster (scheduler file or address); usage errors fail fast, before any write."""
    from distributed import Client

    hint = "--scheduler"
    if os.path.isfile(scheduler):
        kwargs: dict[str, Any] = {"scheduler_file": scheduler}
    else:
        text = scheduler.strip()
        protocol, _, rest = text.rpartition("://") if "://" in text else ("tcp", "", text)
        match = re.fullmatch(r"(\[[0-9a-fA-F:]+\]|[\w.\-]+):(\d+)/?", rest)
        if protocol == "tcp" and match is None or not rest:
            raise click.BadParameter(
                f"{scheduler!r} is neither an existing scheduler file nor a scheduler address such as"
                " tcp://host:8786", param_hint=hint)
        if protocol == "tcp":
            host, port = match.group(1).strip("[]"), int(match.group(2))
            try:
                socket.create_connection((host, port), timeout=5).close()
            except OSError as exc:
                raise click.BadParameter(f"no dask scheduler answers at {scheduler!r} ({exc})", param_hint=hint) \
                    from exc
        kwargs = {"address": text}
    try:
        return Client(timeout="30s", set_as_default=False, **kwargs)
    except Exception as exc:  # OSError, TimeoutError, ValueError for a malformed file
        raise click.BadParameter(f"cannot connect to the dask scheduler {scheduler!r}: {exc}", param_hint=hint) \
            from exc


#: Sections of a survey configuration whose fields are `rifs survey` flags (galaxies.source is GALAXIES).
_SURVEY_FLAG_SECTIONS = {name: cls.FIELDS for name, cls in
                         {**SurveyConfig.SECTION_TYPES, "observing": ObservingOptions}.items()}
_SURVEY_RENAMES = {"outputs.store": "out"}


@main.command(context_settings=CONTEXT)
@click.argument("galaxies", required=False, type=click.Path(exists=True, path_type=str))
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False, path_type=str), default=None,
              help="Survey configuration (TOML: [plan], [galaxies], [outputs], [cluster], [observing]); flags"
                   " override it.")
@click.option("--print-config", is_flag=True, help="Print the resolved configuration (TOML) and exit.")
@config_flags(_SURVEY_FLAG_SECTIONS, renames=_SURVEY_RENAMES, skip=("galaxies.source",))
@click.option("--quiet", "-q", is_flag=True, help="No progress lines, no catalogue.")
@click.option("--storage-options", "storage_options", default=None, metavar="JSON", help=_STORAGE_HELP)
def survey(galaxies: str | None, config_file: str | None, print_config: bool, quiet: bool,
           storage_options: str | None = None, **flags: Any) -> None:
    """Run a synthetic survey into one Zarr store; rerunning it resumes.

    GALAXIES is a directory of TNG LOSVD FITS files, or a galaxy table (.csv,
    .ecsv, .fits) with columns galaxy_id, r_eff_kpc, source (cube file) and
    optionally sightline, cube_rotation_deg, stellar_mass_msun.  Or use --demo
    (it observes with the MaNGA LSF and noise unless told otherwise).
    Every field of the configuration file is also a flag (values: numbers,
    'none', A,B lists, KEY=VALUE,... tables); the resolved configuration is
    recorded in the store (`rifs show STORE` prints it).

    \b
    Examples:
      rifs survey --demo --out demo.zarr --png-dir demo_png
      rifs survey --config survey.toml --workers 4 --noise snr=5,reference_surface_brightness=50
      rifs survey tng_cubes/ --out tng.zarr --scheduler scheduler.json
    """
    overrides = collect_flags(flags, _SURVEY_FLAG_SECTIONS, _SURVEY_RENAMES)
    if galaxies is not None:
        overrides.setdefault("galaxies", {})["source"] = os.path.abspath(galaxies)
    try:
        cfg = SurveyConfig.from_toml(config_file, overrides)
        if print_config:
            click.echo(cfg.to_toml(), nl=False)
            return
        if cfg.outputs.store is None:
            raise _usage("give the survey store: --out survey.zarr (or outputs.store in --config)")
        png_dir = cfg.outputs.png_dir
        if png_dir and os.path.isfile(png_dir):
            raise click.BadParameter(f"{png_dir!r} is a file, not a directory", param_hint="--png-dir")
        built = cfg.build()
        check_store(open_store(cfg.outputs.store, storage_options), built[0], options=cfg.observing,
                    overwrite=cfg.outputs.overwrite)
    except RifsError as exc:
        raise _usage(str(exc)) from None

    client: Any = None
    if cfg.cluster.scheduler:
        client = _connect_scheduler(cfg.cluster.scheduler)
    try:
        result = run_configured_survey(cfg, client=client, progress=not quiet, built=built,
                                       storage_options=storage_options)
    except RifsError as exc:  # raised before anything is written (see run_survey)
        raise _usage(str(exc)) from None
    finally:
        if client is not None:
            client.close()
    if png_dir:
        _write_pngs(result.catalogue, png_dir, quiet)
    if not quiet:
        _print_catalogue(result.catalogue.table)
        click.echo(str(result))
    if not result.ok:
        click.echo(f"{result.n_failed} observation(s) failed; rerun the same command to retry them", err=True)
        sys.exit(1)


# ----------------------------------------------------------------------------
# rifs catalogue / show / verify
# ----------------------------------------------------------------------------


def _open_catalogue(store: str, rebuild: bool = False, storage_options: str | None = None) -> Any:
    try:
        return open_catalogue(open_store(store, storage_options), rebuild=rebuild)
    except RifsError as exc:
        raise _usage(str(exc)) from None


def _criterion(text: str, table: Any) -> tuple[str, list[Any]]:
    if "=" not in text:
        raise click.BadParameter(f"{text!r} is not COLUMN=VALUE[,VALUE...]", param_hint="--where")
    name, _, raw = text.partition("=")
    name = name.strip()
    if name not in table.columns:
        raise click.BadParameter(f"no column {name!r}; columns: {', '.join(table.columns)}", param_hint="--where")
    values: list[Any] = []
    kind = table[name].dtype.kind
    for item in raw.split(","):
        item = item.strip()
        if kind in "iuf":
            try:
                values.append(int(item) if kind in "iu" else float(item))
            except ValueError:
                raise click.BadParameter(f"column {name!r} holds numbers, got {item!r}", param_hint="--where") \
                    from None
        else:
            values.append(item)
    if kind == "f":
        return name, [lambda col, v=v: np.isclose(col.to_numpy(dtype=float), v) for v in values]
    return name, values


@main.command("catalogue", context_settings=CONTEXT)
@click.argument("store", type=_STORE)
@click.option("--where", "where", multiple=True, metavar="COLUMN=VALUE[,VALUE...]",
              help="Keep rows whose COLUMN is one of the values (repeatable; all must hold; floats match to"
                   " 1e-5 relative, use --query for ranges).")
@click.option("--query", default=None, metavar="EXPR", help="pandas query, e.g. 'redshift < 0.05 and n_fibres > 100'.")
@click.option("--columns", default=None, metavar="A,B,...", help="Columns to show (format table; default a summary).")
@click.option("--format", "fmt", type=click.Choice(["table", "ecsv", "csv", "votable", "fits"]), default="table",
              show_default=True, help="Output format.")
@click.option("--output", "-o", type=click.Path(dir_okay=False, path_type=str), default=None,
              help="Write to this file instead of standard output (needed for votable and fits).")
@click.option("--rebuild", is_flag=True, help="Scan the observation groups instead of reading the stored table.")
@click.option("--storage-options", "storage_options", default=None, metavar="JSON", help=_STORAGE_HELP)
def catalogue_cmd(store: str, where: tuple[str, ...], query: str | None, columns: str | None, fmt: str,
                  output: str | None, rebuild: bool, storage_options: str | None = None) -> None:
    """Print or export the catalogue of a survey store (one row per observation).

    \b
    Examples:
      rifs catalogue demo.zarr --where design=N127 --where sample=secondary
      rifs catalogue demo.zarr --format ecsv -o demo.ecsv
    """
    cat = _open_catalogue(store, rebuild, storage_options)
    for text in where:
        name, values = _criterion(text, cat.table)
        if values and callable(values[0]):
            funcs = values
            cat = cat.where(**{name: lambda col, funcs=funcs: np.logical_or.reduce([f(col) for f in funcs])})
        else:
            cat = cat.where(**{name: values})
    if query:
        try:
            cat = cat.query(query)
        except RifsError as exc:
            raise click.BadParameter(str(exc), param_hint="--query") from None
    if fmt in ("votable", "fits") and output is None:
        raise click.BadParameter(f"--format {fmt} is binary: give --output FILE", param_hint="--output")
    if fmt == "table":
        if columns:
            shown = [c.strip() for c in columns.split(",") if c.strip()]
            unknown = [c for c in shown if c not in cat.table.columns]
            if unknown:
                raise click.BadParameter(f"unknown column(s) {unknown}; columns: {', '.join(cat.table.columns)}",
                                         param_hint="--columns")
        else:
            shown = [c for c in _SUMMARY_COLUMNS if c in cat.table.columns]
        with pd.option_context("display.max_rows", None, "display.width", 160, "display.float_format",
                               "{:.4g}".format):
            text = cat.table[shown].to_string(index=False) if len(cat) else "(no observations match)"
        if output:
            with open(output, "w", encoding="utf-8") as fh:
                fh.write(text + "\n")
        else:
            click.echo(text)
        return
    if output:
        cat.write(output, format=fmt, overwrite=True)
        click.echo(f"wrote {len(cat)} rows to {output}", err=True)
        return
    buffer = io.StringIO()
    cat.to_table().write(buffer, format="ascii.ecsv" if fmt == "ecsv" else "ascii.csv")
    click.echo(buffer.getvalue().rstrip("\n"))


def _print_stored_config(store: str, storage_options: str | None = None) -> None:
    """The resolved configuration a survey store recorded (TOML), or its observing options for older stores."""
    path = open_store(store, storage_options)
    if not is_survey_store(path):
        raise _usage(f"{store!r} is not a survey store (rifs show STORE prints a survey's configuration)")
    stored = stored_config(path)
    if stored is not None:
        click.echo(SurveyConfig.from_dict(stored).to_toml(), nl=False)
        return
    options = (node_attrs(path, "") or {}).get("rifs_options")
    click.echo("# this store records no survey configuration (made before rifs_xr recorded it); its observing"
               f" options:\n{options}")


@main.command(context_settings=CONTEXT)
@click.argument("store", type=_STORE)
@click.argument("obs_id", required=False)
@click.option("--png", type=click.Path(dir_okay=False, path_type=str), default=None,
              help="Output image file (with OBS_ID).")
@click.option("--dpi", type=click.IntRange(min=20), default=120, show_default=True)
@click.option("--config", "show_config", is_flag=True, help="Print the survey's resolved configuration (TOML).")
@click.option("--storage-options", "storage_options", default=None, metavar="JSON", help=_STORAGE_HELP)
def show(store: str, obs_id: str | None, png: str | None, dpi: int, show_config: bool,
         storage_options: str | None = None) -> None:
    """Print a survey's configuration, or plot ideal vs observed moment maps of one observation.

    Without OBS_ID (or with --config): the resolved configuration the
    survey was run with, as TOML (`rifs survey --config FILE` reruns it).
    With OBS_ID and --png: columns of the ideal maps of the input (arcsec at
    the redshift, kpc on top) and the observed maps (surface density,
    velocity, dispersion); the dashed circle is the IFU footprint.
    """
    if obs_id is None or show_config:
        _print_stored_config(store, storage_options)
        if obs_id is None:
            return
    if png is None:
        raise click.BadParameter("give --png FILE to plot an observation", param_hint="--png")
    cat = _open_catalogue(store, storage_options=storage_options)
    _save_plot(lambda: cat.plot(obs_id), png, dpi)


@main.command(context_settings=CONTEXT)
@click.argument("store", type=_STORE)
@click.option("--quiet", "-q", is_flag=True, help="Print only problems.")
@click.option("--storage-options", "storage_options", default=None, metavar="JSON", help=_STORAGE_HELP)
def verify(store: str, quiet: bool, storage_options: str | None = None) -> None:
    """Check that every observation is complete and that every chunk of every array reads.

    Names the observation and the array of each missing or corrupted chunk;
    exits with status 1 if there is any problem (a rerun of the survey redoes
    those observations).  Also checks a single observation written by
    `rifs observe`.
    """
    try:
        path = open_store(store, storage_options)
        attrs = node_attrs(path, "")
    except RifsError as exc:
        raise _usage(str(exc)) from None
    if is_survey_store(path):
        report = verify_survey(path)
    elif attrs is not None and attrs.get("rifs_product") == "observation":
        report = verify_observation(path)
    else:
        raise _usage(f"{store!r} is neither a survey store nor an observation written by rifs_xr")
    if report.ok:
        if not quiet:
            click.echo(str(report))
        return
    click.echo(str(report))
    sys.exit(1)


@main.command(context_settings=CONTEXT)
@click.argument("names", nargs=-1, metavar="[NAME]...")
@click.option("--png", type=click.Path(dir_okay=False, path_type=str), default=None,
              help="Plot the designs (all exposures, one panel each) to this image file.")
@click.option("--instrument", "instrument_files", multiple=True, type=click.Path(exists=True, dir_okay=False),
              help="Register a user instrument TOML file first (repeatable).")
@click.option("--ncols", type=click.IntRange(min=1), default=4, show_default=True)
@click.option("--dpi", type=click.IntRange(min=20), default=100, show_default=True)
def designs(names: tuple[str, ...], png: str | None, instrument_files: tuple[str, ...], ncols: int, dpi: int) -> None:
    """List the IFU designs of the instrument registry, or plot them (--png).

    Examples: rifs designs;  rifs designs H37 H91 H169 --png hector.png;
    rifs designs --instrument my_ifu.toml MY61 --png my.png
    """
    try:
        for path in instrument_files:
            register_instrument(path, overwrite=True)
        rows = design_table(names or None)
        if png is None:
            click.echo(f"{'design':<8} {'instrument':<10} {'fibres':>6} {'exp':>4} {'core':>6} {'pitch':>7} "
                       f"{'footprint':>10}  (arcsec)")
            for r in rows:
                click.echo(f"{r['design']:<8} {r['instrument']:<10} {r['n_bundle_fibres']:>6} {r['n_exposures']:>4} "
                           f"{r['core_diameter_arcsec']:>6.3f} {r['pitch_arcsec'] or 0:>7.3f} "
                           f"{r['footprint_diameter_arcsec']:>10.2f}")
            return
    except RifsError as exc:
        raise _usage(str(exc)) from None
    _save_plot(lambda: plot_designs(names or None, ncols=ncols), png, dpi)


@main.command(context_settings=CONTEXT)
@click.argument("store", type=_STORE)
@click.option("--manga", "directory", required=True, type=click.Path(file_okay=False, path_type=str),
              help="MaNGA DRP root directory (MANGA_SPECTRO_REDUX); files go to DIR/DRPVER/.")
@click.option("--drpver", default=DEFAULT_DRPVER, show_default=True, help="DRP version directory.")
@click.option("--obs", "obs_ids", multiple=True, metavar="OBS_ID", help="Export only these observations (repeatable).")
@click.option("--overwrite", is_flag=True, help="Rewrite files that exist (default: keep them, they are complete).")
@click.option("--no-pad", is_flag=True, help="Keep the data's channels (the same as --pad never).")
@click.option("--pad", "pad", type=click.Choice(["auto", "always", "never"]), default="auto", show_default=True,
              help="Pad to the full DRP grid (masked): auto = only where the data are > 80% of the grid's channels"
                   " (the DAP analyses spectra with > 80% good channels), else the data's own channels.")
@click.option("--quiet", "-q", is_flag=True, help="No summary.")
@click.option("--storage-options", "storage_options", default=None, metavar="JSON", help=_STORAGE_HELP)
def export(store: str, directory: str, drpver: str, obs_ids: tuple[str, ...], overwrite: bool, no_pad: bool,
           quiet: bool, pad: str = "auto", storage_options: str | None = None) -> None:
    """Write a survey store as a MaNGA DRP directory the DAP runs on (cubes, RSS, intrinsic, drpall).

    Per observation DIR/DRPVER/<plate>/stack/manga-<plate>-<ifu>-LOGCUBE.fits.gz, -LOGRSS.fits.gz
    (LIN* for linear grids) and -INTRINSIC.fits; DIR/DRPVER/drpall-DRPVER.fits.  Files are written
    atomically; a rerun skips the complete ones.  Cubes that are not the DRP's reconstruction are
    rebuilt from the stored RSS on the DRP's grid (what manga_dap recomputes its covariance on).
    Then, e.g.: rundap --redux_path DIR/DRPVER --drpver DRPVER --analysis_path ANALYSIS
    """
    chosen = False if no_pad else {"auto": "auto", "always": True, "never": False}[pad]
    try:
        result = export_manga(store if is_url(store) else os.path.abspath(store), directory, drpver=drpver,
                              obs_ids=list(obs_ids) or None, overwrite=overwrite, pad=chosen,
                              storage_options=storage_options)
    except RifsError as exc:
        raise _usage(str(exc)) from None
    if not quiet:
        click.echo(str(result))


if __name__ == "__main__":  # pragma: no cover
    main()
