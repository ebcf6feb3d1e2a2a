"""A survey store as a MaNGA DRP directory the DAP runs on unchanged: :func:`export_manga`.

Layout (what ``mangadap.config.manga`` expects, ``MANGA_SPECTRO_REDUX=<DIR>``)::

    <DIR>/<drpver>/drpall-<drpver>.fits
    <DIR>/<drpver>/<plate>/stack/manga-<plate>-<ifu>-LOGCUBE.fits.gz   (LINCUBE for linear grids)
    <DIR>/<drpver>/<plate>/stack/manga-<plate>-<ifu>-LOGRSS.fits.gz    (LINRSS)
    <DIR>/<drpver>/<plate>/stack/manga-<plate>-<ifu>-INTRINSIC.fits

The DAP's survey command (``rundap --redux_path <DIR>/<drpver> --drpver <drpver> ...``) builds its
``drpcomplete`` table with :class:`mangadap.survey.drpcomplete.DRPComplete`, which reads ``PLATEIFU``,
``plate``, ``ifudsgn``, ``mangaid`` (``<catid>-<index>``), ``objra``, ``objdec``, ``nsa_version``,
``nsa_nsaid``, ``mngtarg1``, ``mngtarg3``, ``z``, ``nsa_elpetro_ba``, ``nsa_elpetro_phi`` and
``nsa_elpetro_th50_r`` from the drpall file, keeps bundles with ``ifudesign // 100 >= 19`` and analyses
rows with ``mngtarg1 > 0`` (Westfall et al. 2019, AJ 158, 231, §3; sdss-mangadap 4.x).

Mock identifiers (deterministic for a store: they depend on its plan only)
    ``plate, ifudesign`` = :func:`rifs_xr.io.synthetic_plateifu` of the observation (plate >= 990000,
    ifudesign = 100 x bundle fibres + 1..99); a clash inside the survey moves the later observation
    (in ``obs_id`` order) to the next free ifudesign, then plate.  ``mangaid = 99-<k>`` with ``k`` the
    position of the galaxy in the sorted galaxy ids (one galaxy, one mangaid, as in MaNGA);
    ``objra = ifura = (150 + 0.1 k) mod 360``, ``objdec = ifudec = 0``; ``mngtarg1`` bit 10 / 11 / 12
    (Primary / Secondary / Colour-Enhanced v1_2_0, Wake et al. 2017, AJ 154, 86), other samples bit 10.
    ``nsa_elpetro_th50_r`` is the plan's ``r_eff_arcsec``, ``nsa_elpetro_mass`` its stellar mass
    (-9999 when unknown), ``nsa_elpetro_ba`` the cosine of the input's ``inclination_deg`` attr (1 when
    unknown), ``nsa_elpetro_phi`` 0.

DAP runs (:mod:`rifs_xr.survey.drp_ready`)
    ``manga_dap``'s reduction assessment recomputes a covariance matrix from the RSS on the DRP's own
    grid (``MaNGADataCube.covariance_matrix``), so the exported cube is the DRP's reconstruction
    (``Reconstruction.manga(drp_compatible=True)``, Law et al. 2016 grid): the stored cube when the survey
    made it so (``run_survey(manga_fits=...)`` does), else rebuilt from the stored RSS (header card
    ``RIFSCUBE``).  ``pad="auto"`` pads to the DRP grid only where the DAP's 80 % good-channel rule still
    keeps the spectra.

Per observation (one task each, lazily, on the active dask client if there is one)
    The LOGCUBE has the DRP extensions (:func:`rifs_xr.io.to_manga_fits` with ``pad_to_drp``,
    ``lsfpre``, ``psf``, ``correlation``): the wavelength axis padded to the full DRP grid (masked
    ``NOCOV | DONOTUSE``), ``LSFPRE``, ``GPSF``..``ZPSF`` (:func:`point_source_psf`) and ``GFWHM``..,
    ``GCORREL``.. (:func:`rifs_xr.covariance.correlation_matrices` at the bands inside the data).  The
    intrinsic product (:func:`intrinsic_product`) goes to the store (``obs/<obs_id>/intrinsic``) and
    next to the cube.  Every file is written under a temporary name and renamed (atomic); an existing
    file is complete and skipped, so an interrupted export is finished by running it again.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import dask
import numpy as np
import pandas as pd
import xarray as xr
import zarr
from astropy.io import fits

from .. import __version__
from .._conventions import plain
from ..covariance import MANGA_CORRELATION_BANDS, correlation_matrices
from ..errors import ValidationError
from ..io import open_observation, to_manga_fits, to_manga_rss_fits
from ..io.cubes import open_cube
from ..io.manga_format import MANGA_FLUX_UNITS, file_mode, manga_file_name, synthetic_plateifu, wavelength_axis
from ..moments import moments
from ..observe import convolve_seeing
from ..reconstruction_config import Reconstruction
from .drp_ready import CUBE_ORIGIN_KEY, choose_padding, drp_cube
from .inputs import load_source, rotate_cube
from .options import ObservingOptions
from .run import observe_row
from ..io.storage import StoreLocation
from .store import node_attrs, node_json, obs_group, read_plan, require_survey_store, row_status

__all__ = ["DEFAULT_DRPVER", "ExportResult", "manga_identifiers", "drpall_table", "point_source_psf",
           "intrinsic_product", "export_observation", "export_manga"]

#: DRP version directory written (the layout of DRP v3_1_1, the DAP's default).
DEFAULT_DRPVER = "v3_1_1"
_TARGET_BITS = {"primary": 1 << 10, "secondary": 1 << 11, "colour_enhanced": 1 << 12}
_INTRINSIC_DONE = "rifs_intrinsic_complete"


# ----------------------------------------------------------------------------- identifiers and drpall


def _bundle_fibres(design: str) -> int:
    text = str(design).upper()
    if text.startswith("N") and text[1:].isdigit():
        return int(text[1:])
    return 61 if text == "SAMI" else 0


def manga_identifiers(plan: pd.DataFrame) -> pd.DataFrame:
    """Mock plate, ifudesign, mangaid and pointing of every observation of a plan (see the module notes).

    Examples
    --------
    >>> from rifs_xr.survey import plan_survey
    >>> ids = manga_identifiers(plan_survey([{"galaxy_id": "g1", "r_eff_kpc": 4.0}], seed=0))
    >>> ids["mangaid"].tolist(), bool(ids["plateifu"].is_unique), bool((ids["ifudesign"] // 100 >= 19).all())
    (['99-0', '99-0'], True, True)
    """
    rows = plan.sort_values("obs_id").to_dict("records")
    galaxies = {g: k for k, g in enumerate(sorted({str(r["galaxy_id"]) for r in rows}))}
    taken: set[tuple[int, int]] = set()
    out = []
    for row in rows:
        n = _bundle_fibres(row["design"])
        plate, ifu = synthetic_plateifu({"galaxy_id": row["galaxy_id"], "sample": row.get("sample"),
                                         "sightline": row.get("sightline"), "observation_id": row["obs_id"],
                                         "design_name": row["design"], "design_n_bundle_fibres": n,
                                         "redshift": row["redshift"], "seed": row["seed"]})
        while (plate, ifu) in taken:  # the next free ifudesign of the bundle size, then the next plate
            ifu = ifu + 1 if ifu % 100 < 99 else 100 * n + 1
            if ifu == 100 * n + 1:
                plate = 990000 + (plate - 990000 + 1) % 10000
        taken.add((plate, ifu))
        k = galaxies[str(row["galaxy_id"])]
        ra = (150.0 + 0.1 * k) % 360.0
        out.append({"obs_id": row["obs_id"], "plate": plate, "ifudesign": ifu, "plateifu": f"{plate}-{ifu}",
                    "mangaid": f"99-{k}", "catindx": k, "ra": ra, "dec": 0.0, "ifudesignsize": n})
    return pd.DataFrame(out).set_index("obs_id", drop=False)


def drpall_table(plan: pd.DataFrame, ids: pd.DataFrame, modes: Mapping[str, str], extra: Mapping[str, dict]) -> fits.BinTableHDU:
    """The drpall-like summary table of the exported observations (``modes``: obs_id -> LOGCUBE / LINCUBE)."""
    rows = plan.set_index("obs_id").loc[list(modes)]
    sel = ids.loc[list(modes)]

    def num(name: str, default: float = -9999.0) -> np.ndarray:
        if name not in rows:
            return np.full(len(rows), default)
        v = pd.to_numeric(rows[name], errors="coerce").to_numpy(dtype=np.float64)
        return np.where(np.isfinite(v), v, default)

    ba = np.array([extra[o].get("ba", 1.0) for o in modes], dtype=np.float64)
    cols = [
        ("PLATEIFU", "20A", sel["plateifu"].to_numpy(str)), ("PLATE", "1J", sel["plate"].to_numpy(np.int32)),
        ("IFUDSGN", "10A", sel["ifudesign"].astype(str).to_numpy(str)),
        ("MANGAID", "20A", sel["mangaid"].to_numpy(str)),
        ("OBJRA", "1D", sel["ra"].to_numpy(np.float64)), ("OBJDEC", "1D", sel["dec"].to_numpy(np.float64)),
        ("IFURA", "1D", sel["ra"].to_numpy(np.float64)), ("IFUDEC", "1D", sel["dec"].to_numpy(np.float64)),
        ("IFUDESIGNSIZE", "1J", sel["ifudesignsize"].to_numpy(np.int32)),
        ("MNGTARG1", "1J", np.array([_TARGET_BITS.get(str(s), 1 << 10) for s in rows.get("sample", ["primary"] * len(rows))], np.int32)),
        ("MNGTARG2", "1J", np.zeros(len(rows), np.int32)), ("MNGTARG3", "1J", np.zeros(len(rows), np.int32)),
        ("Z", "1D", num("redshift")), ("NSA_Z", "1D", num("redshift")),
        ("NSA_VERSION", "10A", np.full(len(rows), "rifs_xr")), ("NSA_NSAID", "1J", sel["catindx"].to_numpy(np.int32)),
        ("NSA_ELPETRO_TH50_R", "1D", num("r_eff_arcsec")), ("NSA_SERSIC_TH50", "1D", num("r_eff_arcsec")),
        ("NSA_ELPETRO_BA", "1D", ba), ("NSA_ELPETRO_PHI", "1D", np.zeros(len(rows))),
        ("NSA_ELPETRO_MASS", "1D", num("stellar_mass_msun")), ("NSA_SERSIC_MASS", "1D", num("stellar_mass_msun")),
        ("DRP3QUAL", "1J", np.zeros(len(rows), np.int32)), ("EBVGAL", "1D", np.zeros(len(rows))),
        ("SEEING", "1D", num("seeing_fwhm_arcsec")), ("MODE", "10A", np.array([modes[o] for o in modes], str)),
        ("OBS_ID", "80A", np.array(list(modes), str)), ("GALAXY_ID", "80A", rows["galaxy_id"].astype(str).to_numpy(str)),
        ("SAMPLE", "30A", rows["sample"].astype(str).to_numpy(str) if "sample" in rows else np.full(len(rows), "")),
        ("DESIGN", "10A", rows["design"].astype(str).to_numpy(str)),
    ]
    hdu = fits.BinTableHDU.from_columns([fits.Column(name=n, format=f, array=a) for n, f, a in cols], name="MANGA")
    hdu.header["RIFSVER"] = (__version__, "rifs_xr version")
    hdu.header["SIMULATD"] = (True, "mock survey (rifs_xr)")
    return hdu


def _atomic_fits(hdul: fits.HDUList, final: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    os.close(fd)
    try:
        hdul.writeto(tmp, overwrite=True)
        os.replace(tmp, final)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return final


# ----------------------------------------------------------------------------- PSF and intrinsic maps


def _options_for(attrs: Mapping[str, Any]) -> ObservingOptions:
    """Noise-free, LSF-free options with the observation's reconstruction (all its recorded parameters,
    ``drp_compatible`` included) and overlap rule."""
    recon = Reconstruction.from_attrs(dict(attrs)) if attrs.get("reconstruction_method") else None
    return ObservingOptions(lsf=None, noise=None, reconstruction=recon, overlap=str(attrs.get("overlap", "exact")),
                            outside="mask")


def _check_same_geometry(obs: Any, reference: Any) -> None:
    """The re-observation used the observation's fibres and grid (else its PSF or maps would not describe it)."""
    if reference is None:
        return
    same = all(np.allclose(np.asarray(obs.cube[a].values), np.asarray(reference.cube[a].values), atol=1e-9)
               for a in ("x", "y") if obs.cube.sizes[a] == reference.cube.sizes[a]) \
        and all(obs.cube.sizes[a] == reference.cube.sizes[a] for a in ("x", "y"))
    for a in ("x_true", "y_true"):
        if a in reference.rss.coords:
            same = same and np.allclose(obs.rss[a].values, reference.rss[a].values, atol=1e-9)
    if not same:
        raise ValidationError(
            f"re-observing {reference.cube.attrs.get('obs_id')!r} did not reproduce its fibre positions and grid;"
            " the store was written by another version or with other options"
        )


def point_source_psf(row: Mapping[str, Any], cube_attrs: Mapping[str, Any],
                     bands: Mapping[str, float] = MANGA_CORRELATION_BANDS, *, pixel_arcsec: float = 0.1,
                     reference: Any = None) -> dict[str, np.ndarray]:
    """Reconstructed images of a point source at the IFU centre, per band, through the observation's chain.

    The point source (one ``pixel_arcsec`` pixel at the field centre, observed frame, at each band's
    wavelength, Angstrom) is observed with the plan row (design, dithers, rotations, seeing, seed) by
    :func:`rifs_xr.survey.observe_row`, noise- and LSF-free, and reconstructed as the observation was;
    each image is normalised to a sum of 1 over the spaxels.  With ``reference`` (the stored
    Observation) the fibre positions and the grid must be the observation's (else ValidationError).
    """
    kpc_per_arcsec = float(cube_attrs["kpc_per_arcsec"])
    size = float(cube_attrs.get("design_footprint_diameter_arcsec", 35.0)) + 6.0 * float(row["seeing_fwhm_arcsec"])
    n = int(np.ceil(size / pixel_arcsec)) | 1  # odd: the centre pixel is centred on the IFU centre
    wave = np.array(list(bands.values()), dtype=np.float64)
    image = np.zeros((wave.size, n, n))
    image[:, n // 2, n // 2] = 1.0
    cube = open_cube(image, channel=wave, channel_units="Angstrom", pixel_scale_kpc=pixel_arcsec * kpc_per_arcsec,
                     frame="observed", flux_units=MANGA_FLUX_UNITS, attrs={"galaxy_id": "psf"})
    point_row = {**row, "cube_rotation_deg": 0.0}
    with dask.config.set(scheduler="synchronous"):
        obs, _ = observe_row(point_row, cube, _options_for(cube_attrs))
        _check_same_geometry(obs, reference)
        flux = np.nan_to_num(obs.cube["flux"].values)
    return {band: flux[k] / flux[k].sum() for k, band in enumerate(bands)}


def _moment_vars(prefix: str, maps: xr.Dataset, dims: tuple[str, str]) -> dict[str, xr.DataArray]:
    out = {}
    for name, var in maps.data_vars.items():
        out[f"{prefix}_{name}"] = xr.DataArray(np.asarray(var.values), dims=dims, attrs=var.attrs)
    return out


def intrinsic_product(row: Mapping[str, Any], losvd: xr.Dataset | None, cube_attrs: Mapping[str, Any],
                      ids: Mapping[str, Any], reference: Any = None) -> xr.Dataset:
    """The ideal maps and input parameters of one observation (what a mock catalogue ships as truth).

    Maps (when ``losvd`` is a velocity cube, the row's unrotated input): moments
    (:func:`rifs_xr.moments`: surface density, velocity, dispersion) of the rotated input as placed
    (``placed_*``, input grid, dims ``y_in, x_in`` in arcsec), of the seeing-convolved input
    (``seeing_*``, same grid, :func:`rifs_xr.convolve_seeing` with the row's seeing) and of the input
    observed by the same fibres, dithers and reconstruction without noise or LSF (``observed_*``, the
    output grid ``y, x`` of the cube: what a perfect fit of the cube's spectra recovers).  Parameters:
    attrs (plan row, identifiers, the observation's seeds).  ``reference``: as for :func:`point_source_psf`.
    """
    attrs = {f"row_{k}": plain(v) for k, v in row.items()}
    attrs.update({k: plain(v) for k, v in ids.items()})
    for key in ("seed", "design_seed", "noise_seed", "seeing_fwhm_arcsec", "redshift", "kpc_per_arcsec",
                "design_name", "reconstruction_method", "galaxy_id", "obs_id"):
        if key in cube_attrs:
            attrs[key] = plain(cube_attrs[key])
    attrs["rifs_product"] = "intrinsic"
    attrs["rifs_xr_version"] = __version__
    if losvd is None or losvd.attrs.get("channel_type") != "velocity":
        attrs["intrinsic_maps"] = "none: no velocity (LOSVD) input for this observation"
        return xr.Dataset(attrs=attrs)
    rotated = rotate_cube(losvd, row["cube_rotation_deg"])
    z, seeing = float(row["redshift"]), float(row["seeing_fwhm_arcsec"])
    with dask.config.set(scheduler="synchronous"):
        placed = moments(rotated)
        blurred = moments(convolve_seeing(rotated, seeing, redshift=z))
        obs, _ = observe_row(row, losvd, _options_for(cube_attrs))
        _check_same_geometry(obs, reference)
        observed = moments(obs.cube)
        data = {**_moment_vars("placed", placed, ("y_in", "x_in")), **_moment_vars("seeing", blurred, ("y_in", "x_in")),
                **_moment_vars("observed", observed, ("y", "x"))}
    scale = float(cube_attrs["kpc_per_arcsec"])
    ny, nx = placed.sizes["y"], placed.sizes["x"]
    pix = float(rotated.attrs.get("pixel_scale_kpc", 1.0)) / scale
    coords = {"y_in": ("y_in", (np.arange(ny) + 0.5 - ny / 2) * pix, {"units": "arcsec"}),
              "x_in": ("x_in", (np.arange(nx) + 0.5 - nx / 2) * pix, {"units": "arcsec"}),
              "y": ("y", obs.cube["y"].values, {"units": "arcsec"}), "x": ("x", obs.cube["x"].values, {"units": "arcsec"})}
    attrs["intrinsic_maps"] = "placed, seeing, observed"
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _intrinsic_fits(ds: xr.Dataset) -> fits.HDUList:
    primary = fits.PrimaryHDU()
    primary.header["RIFSPROD"] = ("intrinsic", "rifs_xr intrinsic product")
    for key, value in ds.attrs.items():
        if key.startswith("row_"):
            continue
        card = key.upper()[:8] if len(key) <= 8 else None
        if card and isinstance(value, (int, float, str, bool)):
            primary.header[card] = value
    primary.header["RIFSATTR"] = json.dumps({k: v for k, v in ds.attrs.items()}, default=str)
    hdus = [primary]
    for name, var in ds.data_vars.items():
        hdu = fits.ImageHDU(np.asarray(var.values, dtype=np.float32), name=name.upper()[:68])
        hdu.header["BUNIT"] = str(var.attrs.get("units", ""))
        x, y = ds[var.dims[1]].values, ds[var.dims[0]].values
        hdu.header["CRPIX1"], hdu.header["CRVAL1"], hdu.header["CDELT1"] = 1.0, float(x[0]), float(x[1] - x[0])
        hdu.header["CRPIX2"], hdu.header["CRVAL2"], hdu.header["CDELT2"] = 1.0, float(y[0]), float(y[1] - y[0])
        hdu.header["CUNIT1"] = hdu.header["CUNIT2"] = "arcsec"
        hdus.append(hdu)
    return fits.HDUList(hdus)


def _write_intrinsic_group(store: str, obs_id: str, ds: xr.Dataset) -> None:
    group = f"{obs_group(obs_id)}/intrinsic"
    attrs = node_attrs(store, group)
    if attrs and attrs.get(_INTRINSIC_DONE) and attrs.get("intrinsic_maps") == ds.attrs.get("intrinsic_maps"):
        return  # complete, with the same maps (a product without maps is replaced by one with them)
    clean = ds.copy()
    clean.attrs = {k: (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in ds.attrs.items()}
    target = store.zarr_store() if isinstance(store, StoreLocation) else store  # a URL store: its zarr store
    clean.to_zarr(target, group=group, mode="w", zarr_format=3, consolidated=False)
    zarr.open_group(target, path=group, mode="r+", use_consolidated=False).attrs[_INTRINSIC_DONE] = True


# ----------------------------------------------------------------------------- one observation, a whole store


def _ba(source: xr.Dataset | None) -> float:
    incl = None if source is None else source.attrs.get("inclination_deg")
    try:
        return float(np.clip(np.cos(np.radians(float(incl))), 0.05, 1.0)) if incl is not None else 1.0
    except (TypeError, ValueError):
        return 1.0


def _as_losvd(value: Any) -> xr.Dataset | None:
    if value is None:
        return None
    return value.to_dataset() if hasattr(value, "to_dataset") and not isinstance(value, xr.Dataset) else value


def _maps_now_available(store: str, obs_id: str, losvd: xr.Dataset | None) -> bool:
    """Whether the stored intrinsic product has no maps while a velocity input is now given (e.g. the
    ``run_survey(manga_fits=...)`` export of spectral inputs, then ``export_manga(losvd=...)``)."""
    if losvd is None or losvd.attrs.get("channel_type") != "velocity":
        return False
    attrs = node_attrs(store, f"{obs_group(obs_id)}/intrinsic") or {}
    return bool(attrs) and str(attrs.get("intrinsic_maps", "")).startswith("none")


def _paths(directory: Path, drpver: str, ids: Mapping[str, Any], mode: str) -> dict[str, Path]:
    stack = directory / drpver / str(ids["plate"]) / "stack"
    plate, ifu = int(ids["plate"]), int(ids["ifudesign"])
    return {"cube": stack / manga_file_name(plate, ifu, mode),
            "rss": stack / manga_file_name(plate, ifu, mode.replace("CUBE", "RSS")),
            "intrinsic": stack / f"manga-{plate}-{ifu}-INTRINSIC.fits"}


def _with_lsfpre(rss: xr.Dataset) -> xr.Dataset:
    """The RSS with its LSF sigma per fibre (``lsf_pre_sigma``, written as LSFPRE): the DAP reads a cube's
    RSS with the cube's resolution extension (``MaNGADataCube.load_rss``), so both files carry LSFPRE."""
    if "lsf_sigma" not in rss.coords or "lsf_pre_sigma" in rss.variables:
        return rss
    sigma = rss["lsf_sigma"].reset_coords(drop=True).variable.set_dims({"fibre": rss.sizes["fibre"], "channel": rss.sizes["channel"]})
    return rss.assign(lsf_pre_sigma=xr.Variable(("fibre", "channel"), sigma.data, {"units": rss["lsf_sigma"].attrs.get("units", "Angstrom")}))


def export_observation(store: str, row: Mapping[str, Any], ids: Mapping[str, Any], directory: Any,
                       drpver: str = DEFAULT_DRPVER, *, losvd: Any = None, overwrite: bool = False,
                       compresslevel: int = 6, pad: Any = "auto") -> dict[str, Any]:
    """Write the LOGCUBE, LOGRSS and INTRINSIC files of one complete observation (see the module notes).

    A stored cube that is not the DRP's reconstruction is rebuilt from the stored RSS on the DRP grid
    (:func:`~rifs_xr.survey.drp_ready.drp_cube`); ``pad`` as for :func:`export_manga`
    (:func:`~rifs_xr.survey.drp_ready.choose_padding`).  Returns ``{"obs_id", "status" ("written" |
    "skipped"), "mode", "files", "ba", "rebuilt", "padded", "pad_refused"}``; files that exist are complete
    (written atomically) and kept unless ``overwrite``.
    """
    obs_id = str(row["obs_id"])
    source = load_source(store, str(row["source"]))
    losvd = source if source.attrs.get("channel_type") == "velocity" else _as_losvd(losvd)
    stored = open_observation(store, obs_group(obs_id))
    obs = drp_cube(stored)
    rebuilt = obs is not stored
    if not rebuilt:
        obs.cube.attrs[CUBE_ORIGIN_KEY] = "the stored cube (the DRP's reconstruction)"
    wave = wavelength_axis(obs.cube, "cube")
    mode, _ = file_mode(wave, None, "CUBE", "cube")
    paths = _paths(Path(directory), drpver, ids, mode)
    pad, refused = choose_padding(wave, mode, pad)
    result = {"obs_id": obs_id, "mode": mode, "files": {k: str(v) for k, v in paths.items()}, "ba": _ba(losvd),
              "rebuilt": rebuilt, "padded": pad is not None, "pad_refused": refused}
    refresh = _maps_now_available(store, obs_id, losvd)  # an intrinsic product without maps, and now a LOSVD
    if not overwrite and not refresh and all(p.exists() for p in paths.values()):
        return {**result, "status": "skipped"}
    paths["cube"].parent.mkdir(parents=True, exist_ok=True)
    if pad is None:  # the data's own channels: PADLO = PADHI = 0 in the header
        obs.cube.attrs["drp_padded_channels"] = [0, 0]
    ident = dict(plate=int(ids["plate"]), ifudesign=int(ids["ifudesign"]), ra=float(ids["ra"]), dec=float(ids["dec"]),
                 overwrite=True, compresslevel=compresslevel, pad_to_drp=pad is not None)
    obs.cube.attrs["MANGAID"] = obs.rss.attrs["MANGAID"] = str(ids["mangaid"])
    with dask.config.set(scheduler="synchronous"):
        if overwrite or not paths["cube"].exists():
            inside = {b: w for b, w in MANGA_CORRELATION_BANDS.items() if wave.min() <= w <= wave.max()}
            corr = None
            if inside:
                corr = correlation_matrices(obs, list(inside.values()), bands=list(inside))
                corr = corr.assign_coords(channel_index=corr["channel_index"] + (pad[0] if pad else 0))
            psf = point_source_psf(row, obs.cube.attrs, reference=obs)
            to_manga_fits(obs, paths["cube"], lsfpre=True, psf=psf, correlation=corr, **ident)
        if overwrite or not paths["rss"].exists():
            to_manga_rss_fits(_with_lsfpre(obs.rss), paths["rss"], **ident)
        if overwrite or refresh or not paths["intrinsic"].exists():
            truth = intrinsic_product(row, losvd, obs.cube.attrs, {**ids, "drpver": drpver}, reference=obs)
            _write_intrinsic_group(store, obs_id, truth)
            _atomic_fits(_intrinsic_fits(truth), paths["intrinsic"])
    return {**result, "status": "written"}


@dataclass(frozen=True, kw_only=True)
class ExportResult:
    """What :func:`export_manga` did: the DRP directory, the drpall file, the files per observation."""

    directory: str
    drpver: str
    drpall: str
    n_written: int
    n_skipped: int
    not_exported: dict[str, str] = field(default_factory=dict)
    files: dict[str, dict[str, str]] = field(default_factory=dict, repr=False)
    rebuilt: tuple[str, ...] = ()
    unpadded: tuple[str, ...] = ()

    def __str__(self) -> str:
        text = (f"{self.n_written} exported, {self.n_skipped} already complete -> {self.directory}/{self.drpver}"
                f" (drpall: {self.drpall})")
        if self.rebuilt:
            text += (f"\n  {len(self.rebuilt)} cube(s) rebuilt from the stored RSS on the DRP's grid (the store's"
                     " cubes are not the DRP's reconstruction)")
        if self.unpadded:
            text += f"\n  {len(self.unpadded)} observation(s) written on their own channels (not padded to the DRP grid)"
        if self.not_exported:
            text += "\n" + "\n".join(f"  not exported {k}: {v}" for k, v in self.not_exported.items())
        return text


def _active_client(client: Any) -> Any:
    if client is not None and client != "synchronous":
        return client
    if client == "synchronous":
        return None
    try:
        from distributed import get_client  # noqa: PLC0415 (optional heavy dependency)

        return get_client()
    except (ImportError, ValueError):
        return None


def _selected_rows(path: str, plan: pd.DataFrame, obs_ids: Any) -> tuple[list[dict], dict[str, str]]:
    rows = plan.to_dict("records")
    if obs_ids is not None:
        wanted = [str(o) for o in ([obs_ids] if isinstance(obs_ids, str) else obs_ids)]
        unknown = sorted(set(wanted) - {str(r["obs_id"]) for r in rows})
        if unknown:
            raise ValidationError(f"obs_ids {unknown} are not in the store's plan")
        rows = [r for r in rows if str(r["obs_id"]) in wanted]
    todo, skipped = [], {}
    for row in rows:
        status, _, _ = row_status(path, row, check_chunks=False)
        if status != "complete":
            skipped[str(row["obs_id"])] = f"observation is {status}"
            continue
        cube_attrs = node_attrs(path, f"{obs_group(str(row['obs_id']))}/cube") or {}
        if cube_attrs.get("channel_type") != "wavelength":
            raise ValidationError(
                f"observation {row['obs_id']!r} is a {cube_attrs.get('channel_type')!r} cube; MaNGA files hold"
                " wavelength cubes: survey spectra (wavelength input cubes, e.g. rifs_xr.spectra.synthesize_spectra)"
            )
        if node_json(path, f"{obs_group(str(row['obs_id']))}/rss/ivar") is None:
            raise ValidationError(
                f"observation {row['obs_id']!r} has no ivar (surveyed with noise=None): MaNGA files carry IVAR and"
                " the DAP fits with it (and the CORREL tables come from it); survey again with noise"
                " (ObservingOptions(noise=Noise(...)) or noise={kind = \"photon\", ...})"
            )
        todo.append(row)
    return todo, skipped


def export_manga(store: Any, directory: Any, *, drpver: str = DEFAULT_DRPVER, obs_ids: Any = None,
                 losvd: Mapping[str, Any] | None = None, client: Any = None, overwrite: bool = False,
                 compresslevel: int = 6, pad: Any = "auto", storage_options: Any = None) -> ExportResult:
    """Write a survey store as a MaNGA DRP directory (cubes, RSS, intrinsic products, drpall) the DAP runs on.

    Cubes that are not the DRP's reconstruction (``Reconstruction.manga(drp_compatible=True)``) are
    rebuilt from the stored RSS on the DRP's grid, as the DRP would make them of those fibre spectra
    (:func:`~rifs_xr.survey.drp_ready.drp_cube`; the header card ``RIFSCUBE`` says so), because
    ``manga_dap`` recomputes the covariance from the RSS on that grid.

    Parameters
    ----------
    store : str or path-like
        A survey store (:func:`~rifs_xr.survey.run_survey`) of wavelength cubes.
    directory : str or path-like
        The DRP root (``MANGA_SPECTRO_REDUX``); files go to ``<directory>/<drpver>/``.
    drpver : str
        DRP version directory (default ``v3_1_1``).
    obs_ids : sequence of str, optional
        Observations to export (default: every complete one).
    losvd : mapping, optional
        ``{source: LOSVD cube or SyntheticGalaxy}`` for wavelength inputs synthesised from LOSVDs, so
        the intrinsic product gets its maps (velocity inputs of the store are used directly).
    client : None, "synchronous" or distributed.Client
        Where the per-observation tasks run: None uses the active dask client if there is one, else
        runs them here, one after the other.
    overwrite : bool
        Rewrite files that exist (default: keep them; they are complete).
    compresslevel : int
        gzip level of the ``.fits.gz`` files.
    pad : "auto", bool
        ``"auto"`` (default): pad spectra on the DRP grid to all its channels (masked), as DRP files are,
        when the data are more than 80 % of the grid's channels -- the DAP analyses only spectra with
        more than ``minimum_frac = 0.8`` good channels over the file (see
        :mod:`rifs_xr.survey.drp_ready`) -- else write the data's own channels (``PADLO = PADHI = 0``,
        one RuntimeWarning).  True: always pad (on-grid data); False: never.
    storage_options : dict or JSON str, optional
        fsspec options of a URL store (``s3://...``; see :func:`~rifs_xr.survey.open_store`).

    Returns
    -------
    ExportResult

    Raises
    ------
    ValidationError
        Unknown obs_ids, observations that are not wavelength cubes, or observations without ivar (a
        survey with ``noise=None``) -- before anything is written.
    StoreError
        Not a survey store.
    """
    path = require_survey_store(store, storage_options)
    plan = read_plan(path)
    if not isinstance(drpver, str) or not drpver or "/" in drpver:
        raise ValidationError(f"drpver must be a directory name such as 'v3_1_1', got {drpver!r}")
    choose_padding(np.empty(0), "LOGCUBE", pad)  # a bad pad fails before anything is written
    todo, not_exported = _selected_rows(path, plan, obs_ids)
    ids = manga_identifiers(plan)
    root = Path(os.fspath(directory)).resolve()
    (root / drpver).mkdir(parents=True, exist_ok=True)
    losvd = dict(losvd or {})
    engine = _active_client(client)
    args = [(path, row, ids.loc[row["obs_id"]].to_dict(), str(root), drpver) for row in todo]
    kwargs = [dict(losvd=losvd.get(str(row["source"])), overwrite=overwrite, compresslevel=compresslevel, pad=pad)
              for row in todo]
    if engine is None:
        results = [export_observation(*a, **k) for a, k in zip(args, kwargs)]
    else:
        futures = [engine.submit(export_observation, *a, **k, pure=False) for a, k in zip(args, kwargs)]
        results = engine.gather(futures)
    modes = {r["obs_id"]: r["mode"] for r in results}
    extra = {r["obs_id"]: {"ba": r["ba"]} for r in results}
    drpall = root / drpver / f"drpall-{drpver}.fits"
    if modes:
        _atomic_fits(fits.HDUList([fits.PrimaryHDU(), drpall_table(plan, ids, modes, extra)]), drpall)
    written = [r for r in results if r["status"] == "written"]
    refused = [r["obs_id"] for r in written if r["pad_refused"]]
    if refused:
        warnings.warn(
            f"{len(refused)} observation(s) (e.g. {refused[0]!r}) cover 80 % or less of the DRP's wavelength grid:"
            " padded, the DAP would reject every spectrum (it needs more than 80 % good channels), so they are"
            " written on their own channels (PADLO = PADHI = 0); pad=True pads them anyway",
            RuntimeWarning,
            stacklevel=2,
        )
    return ExportResult(directory=str(root), drpver=drpver, drpall=str(drpall),
                        n_written=sum(r["status"] == "written" for r in results),
                        n_skipped=sum(r["status"] == "skipped" for r in results), not_exported=not_exported,
                        files={r["obs_id"]: r["files"] for r in results},
                        rebuilt=tuple(r["obs_id"] for r in results if r["rebuilt"]),
                        unpadded=tuple(r["obs_id"] for r in written if not r["padded"]))
