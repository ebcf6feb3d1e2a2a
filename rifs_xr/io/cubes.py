"""Input cubes as labelled, lazily loaded, channel-chunked xarray Datasets.

:func:`open_cube` is the single entry point.  Whatever the source (a numpy or
dask array with metadata, an xarray object, a TNG LOSVD FITS file, a generic
FITS cube with a spectral WCS, a netCDF/HDF5 file or a Zarr store) it returns
the same thing:

* data variable ``flux`` with dims ``(channel, y, x)`` and, when given,
  ``variance`` or ``ivar`` (and ``mask``, see below);
* coordinate ``channel`` in km s-1 (velocity cubes), Angstrom (wavelength
  cubes) or the units of another named quantity; ``x`` and ``y`` pixel
  centres in kpc measured from the field centre, ``x[j] = (j + 0.5 - nx/2) p``;
* attrs ``pixel_scale_kpc``, ``channel_type``, ``channel_units`` and
  ``nonfinite_policy``; for wavelength cubes ``frame`` (``"rest"`` or
  ``"observed"``) and ``redshift`` when known (``frame=``/``redshift=``, the
  source's attrs, or FITS ``SPECSYS``/``ZSOURCE``);
* ``flux.attrs["units"]`` when known (``flux_units=``, FITS ``BUNIT`` or the
  source's attribute): they decide the photometry of :func:`rifs_xr.observe`
  (:mod:`rifs_xr.photometry`);
* dask-backed, chunked over ``channel`` only (spatial axes whole), nothing
  read or computed until asked.  Blocks fit the memory budget
  (``block_bytes``); a source that is already chunked along channel (a Zarr
  or netCDF store, a dask array) is read in whole stored chunks per block
  (``aligned_channel_block`` in ``rifs_xr/_plumbing.py``), so that no stored
  chunk is decoded twice; in-memory numpy arrays are viewed, not copied.

Validation of shapes, coordinates, units and metadata happens before anything
is computed.  Non-finite values cannot be found without reading the data, so
they follow an explicit policy (``nonfinite=``):

``"raise"`` (default)
    In-memory numpy arrays are checked at once; lazy arrays (dask, files) are
    checked block by block when computed, and the error names the first
    offending channel.
``"mask"``
    NaN/inf values (in ``flux``, ``variance`` or ``ivar``) are replaced by 0
    and a boolean ``mask`` variable (True = invalid pixel-channel) is added,
    which later stages honour.

Negative ``variance`` or ``ivar`` values are always an error (immediately for
numpy arrays, at compute time for lazy ones).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import astropy.units as u
import dask.array as da
import numpy as np
import xarray as xr

from .._conventions import uniform_spacing
from .._plumbing import (
    aligned_channel_block, channel_block_size, numpy_to_dask, rechunk, regular_chunks, resolve_channel_chunks,
)
from .._validate import one_of, positive
from ..errors import InputFormatError, UnitsError, ValidationError
from ..photometry import check_frame, parse_flux_units
from .channels import CHANNEL_UNITS, channel_kind, normalise_channel
from .fits_lazy import FitsLazyArray, is_tng_header, read_fits_header, tng_cube_layout, wcs_cube_layout

__all__ = ["open_cube", "channel_kind", "CHANNEL_UNITS", "FitsLazyArray"]


_NONFINITE_POLICIES = ("raise", "mask")
_FITS_SUFFIXES = (".fits", ".fit", ".fts", ".fits.gz", ".fit.gz", ".fts.gz")
_NETCDF_SUFFIXES = (".nc", ".nc4", ".h5", ".hdf5", ".he5", ".cdf")
_DERIVED_ATTRS = ("pixel_scale_kpc", "channel_type", "channel_units", "nonfinite_policy")
_MASK_ATTRS = {"long_name": "invalid pixel-channel (True = masked)"}


# --------------------------------------------------------------------------- units and channels










# --------------------------------------------------------------------------- lazy FITS access




# --------------------------------------------------------------------------- block checks


def _bad_channels(block: np.ndarray) -> np.ndarray:
    return np.flatnonzero(~np.isfinite(block).reshape(block.shape[0], -1).all(axis=1))


def _all_finite(values: np.ndarray) -> bool:
    """True when every value is finite: a finite sum proves it (one pass, no boolean temporary)."""
    if not np.issubdtype(values.dtype, np.inexact):
        return True
    with np.errstate(over="ignore", invalid="ignore"):  # an overflowing sum is not an error: checked exactly
        total = np.sum(values)
    return bool(np.isfinite(total)) or bool(np.all(np.isfinite(values)))


def _check_finite_block(block: np.ndarray, name: str, block_info=None) -> np.ndarray:
    if not _all_finite(block):
        where = ""
        if block_info is not None and 0 in block_info:
            start = block_info[0]["array-location"][0][0]
            where = f", in channel {start + int(_bad_channels(block)[0])}"
        first = float(block[~np.isfinite(block)][0])
        raise ValidationError(
            f"{name} contains NaN or inf (first value {first!r}{where}); clean the input or open it with nonfinite='mask'"
            " to treat those values as masked"
        )
    return block


def _check_variance_block(block: np.ndarray, name: str) -> np.ndarray:
    if np.any(block < 0):
        raise ValidationError(
            f"{name} has negative values (minimum {float(np.nanmin(block))!r}); {name} must be >= 0"
        )
    return block


def _as_dask(array: Any, chunk_channels: int) -> da.Array:
    if isinstance(array, da.Array):
        return rechunk(array, {0: chunk_channels, 1: -1, 2: -1})
    if isinstance(array, FitsLazyArray):
        return da.from_array(array, chunks=(chunk_channels, -1, -1), asarray=False, meta=np.array((), array.dtype))
    # in-memory data: blocks are views of the caller's array (no copy, no hashing of its bytes)
    return numpy_to_dask(np.asarray(array), (chunk_channels, -1, -1))


def _validate_variable(
    name: str, array: da.Array, eager: np.ndarray | None, policy: str, is_variance: bool
) -> da.Array:
    """Apply the non-finite policy and the sign check, eagerly when the data are in memory."""
    if eager is not None:
        # a finite sum means every value is finite (one pass, no temporary boolean cube); a sum that
        # overflows, or a NaN/inf, falls through to the exact check
        if policy == "raise" and not _all_finite(eager):
            bad = int(np.count_nonzero(~np.isfinite(eager)))
            channel = int(_bad_channels(eager)[0])
            first = float(eager[channel][~np.isfinite(eager[channel])][0])
            raise ValidationError(
                f"{name} contains {bad} NaN or inf values (first {first!r}, in channel {channel}); clean the input"
                " or pass nonfinite='mask' to treat them as masked"
            )
        if is_variance and np.any(eager < 0):
            raise ValidationError(
                f"{name} has negative values (minimum {float(np.nanmin(eager))!r}); {name} must be >= 0"
            )
        return array
    if policy == "raise":
        array = array.map_blocks(_check_finite_block, name, dtype=array.dtype)
    if is_variance:
        array = array.map_blocks(_check_variance_block, name, dtype=array.dtype)
    return array


def _array_like(name: str, value: Any) -> Any:
    """Leave lazy arrays alone, turn anything else into a numpy array."""
    if isinstance(value, (da.Array, FitsLazyArray, np.ndarray)):
        return value
    try:
        return np.asarray(value)
    except (TypeError, ValueError) as err:
        raise ValidationError(f"{name} must be an array, got {type(value).__name__} ({err})") from None


# --------------------------------------------------------------------------- the common builder


def _build(
    flux: Any,
    *,
    channel: Any = None,
    channel_units: Any = None,
    pixel_scale_kpc: Any = None,
    channel_type: str | None = None,
    variance: Any = None,
    ivar: Any = None,
    mask: Any = None,
    attrs: Mapping[str, Any] | None = None,
    chunks: int | None = None,
    block_bytes: int | None = None,
    nonfinite: str = "raise",
    var_attrs: Mapping[str, Mapping[str, Any]] | None = None,
    masked_before: bool = False,
    flux_units: Any = None,
    frame: str | None = None,
    redshift: Any = None,
) -> xr.Dataset:
    """Validate everything that can be validated without reading data, then wrap lazily.

    ``masked_before`` says the data (an earlier output of this function) were
    already cleaned with ``nonfinite="mask"``, which is then what the
    ``nonfinite_policy`` attribute keeps recording.
    """
    policy = one_of("nonfinite", nonfinite, _NONFINITE_POLICIES)
    flux = _array_like("flux", flux)
    shape = tuple(getattr(flux, "shape", ()))
    if len(shape) != 3:
        raise ValidationError(
            f"a cube must be 3-D (channel, y, x); got {len(shape)}-D data of shape {shape}"
        )
    if any(not isinstance(n, (int, np.integer)) for n in shape):
        raise ValidationError(f"the cube's shape must be known before computing, got {shape}; call compute_chunk_sizes()")
    if min(shape) < 1:
        raise ValidationError(f"a cube must have at least one channel and one pixel, got shape {shape}")
    dtype = np.dtype(getattr(flux, "dtype", np.float64))
    if not (np.issubdtype(dtype, np.number) or dtype == bool) or np.issubdtype(dtype, np.complexfloating):
        raise ValidationError(f"cube data must be real numbers, got dtype {dtype}")
    if variance is not None and ivar is not None:
        raise ValidationError("give either variance= or ivar=, not both (ivar = 1 / variance)")
    if pixel_scale_kpc is None:
        raise ValidationError("pixel_scale_kpc is missing: give the physical size of one pixel in kpc")
    if isinstance(pixel_scale_kpc, u.Quantity):
        try:
            pixel_scale_kpc = pixel_scale_kpc.to_value(u.kpc)
        except u.UnitConversionError:
            raise UnitsError(f"pixel_scale_kpc={pixel_scale_kpc!r} is not a length") from None
    if isinstance(pixel_scale_kpc, bool):
        raise ValidationError(f"pixel_scale_kpc must be a number of kpc, got {pixel_scale_kpc!r}")
    scale = positive("pixel_scale_kpc", pixel_scale_kpc, unit="kpc")
    values, kind, units = normalise_channel(channel, channel_units, channel_type, shape[0])
    if attrs is not None and not isinstance(attrs, Mapping):
        raise ValidationError(f"attrs must be a mapping (dict), got {type(attrs).__name__}")
    if not np.issubdtype(dtype, np.floating):
        dtype = np.dtype(np.float64)
    if block_bytes is not None:  # validate the budget even when chunks= decides the size
        channel_block_size(shape[0], shape[1], shape[2], dtype.itemsize, block_bytes=block_bytes)
    if chunks is None and isinstance(flux, da.Array) and regular_chunks(flux.chunks[0]):  # whole stored chunks per block
        size = aligned_channel_block(flux.chunks[0], channel_block_size(*shape, dtype.itemsize, block_bytes=block_bytes))
    else:  # equal blocks from the budget, or chunks= as given
        size = resolve_channel_chunks(chunks, *shape, dtype.itemsize, block_bytes=block_bytes)
    var_attrs = var_attrs or {}

    def prepare(name: str, array: Any, is_variance: bool) -> da.Array:
        array = _array_like(name, array)
        got = tuple(getattr(array, "shape", ()))
        if got != shape:
            raise ValidationError(f"{name} must have the shape of flux {shape}, got {got}")
        arr_dtype = np.dtype(array.dtype)
        if not (np.issubdtype(arr_dtype, np.number) or arr_dtype == bool) or np.issubdtype(
            arr_dtype, np.complexfloating
        ):
            raise ValidationError(f"{name} must hold real numbers, got dtype {arr_dtype}")
        eager = array if isinstance(array, np.ndarray) else None
        lazy = _as_dask(array, size)
        if not np.issubdtype(lazy.dtype, np.floating):
            lazy = lazy.astype(np.float64)
        return _validate_variable(name, lazy, eager, policy, is_variance)

    flux_lazy = prepare("flux", flux, False)
    extras = {
        name: prepare(name, arr, True) for name, arr in (("variance", variance), ("ivar", ivar)) if arr is not None
    }
    mask_lazy = None
    if mask is not None:
        mask = _array_like("mask", mask)
        if tuple(getattr(mask, "shape", ())) != shape:
            raise ValidationError(f"mask must have the shape of flux {shape}, got {getattr(mask, 'shape', None)}")
        mask_lazy = _as_dask(mask, size).astype(bool)
    if policy == "mask":
        invalid = ~da.isfinite(flux_lazy)
        for lazy in extras.values():
            invalid = invalid | ~da.isfinite(lazy)
        mask_lazy = invalid if mask_lazy is None else (mask_lazy | invalid)
        flux_lazy = da.where(invalid, 0, flux_lazy).astype(flux_lazy.dtype)
        extras = {name: da.where(invalid, 0, lazy).astype(lazy.dtype) for name, lazy in extras.items()}

    dims = ("channel", "y", "x")
    data_vars: dict[str, Any] = {"flux": (dims, flux_lazy, dict(var_attrs.get("flux", {})))}
    for name, lazy in extras.items():
        data_vars[name] = (dims, lazy, dict(var_attrs.get(name, {})))
    if mask_lazy is not None:
        data_vars["mask"] = (dims, mask_lazy, {**var_attrs.get("mask", {}), **_MASK_ATTRS})

    ny, nx = shape[1], shape[2]
    coords = {
        "channel": ("channel", values, {"units": units, "long_name": kind}),
        "y": ("y", (np.arange(ny) + 0.5 - ny / 2) * scale, {"units": "kpc", "long_name": "offset from field centre along rows"}),
        "x": ("x", (np.arange(nx) + 0.5 - nx / 2) * scale, {"units": "kpc", "long_name": "offset from field centre along columns"}),
    }
    out_attrs = {k: v for k, v in dict(attrs or {}).items() if k not in _DERIVED_ATTRS}
    recorded = "mask" if (masked_before and mask_lazy is not None) else policy
    _record_frame(out_attrs, kind, frame, redshift)
    if flux_units is not None:
        parse_flux_units(flux_units)  # UnitsError for a unit astropy does not understand
        data_vars["flux"][2]["units"] = flux_units if isinstance(flux_units, str) else flux_units.to_string()
    out_attrs.update({"pixel_scale_kpc": scale, "channel_type": kind, "channel_units": units, "nonfinite_policy": recorded})
    return xr.Dataset(data_vars, coords=coords, attrs=out_attrs)


def _record_frame(out_attrs: dict[str, Any], kind: str | None, frame: Any, redshift: Any) -> None:
    """Validate and record ``frame`` / ``redshift`` (explicit arguments win over the source's attrs)."""
    explicit = frame is not None or redshift is not None
    if explicit and kind != "wavelength":
        raise ValidationError(
            f"frame= and redshift= describe the wavelengths of a wavelength cube; this cube's channel axis is"
            f" {kind!r} (got frame={frame!r}, redshift={redshift!r})"
        )
    if not explicit:
        if kind != "wavelength" or out_attrs.get("frame") is None:
            return
        frame, redshift = out_attrs.get("frame"), out_attrs.get("redshift")
        if frame == "rest":
            redshift = None
    elif frame == "observed" and redshift is None:
        redshift = out_attrs.get("redshift")  # the source's own (e.g. an observation's placement)
    frame, z = check_frame(frame, redshift)
    if frame is not None:
        out_attrs["frame"] = frame
    if z is not None:
        out_attrs["redshift"] = z
    elif explicit or frame == "rest":
        out_attrs.pop("redshift", None)


# --------------------------------------------------------------------------- xarray sources


def _from_xarray(obj: xr.Dataset | xr.DataArray, opts: dict[str, Any], variable: str | None) -> xr.Dataset:
    if isinstance(obj, xr.DataArray):
        ds = obj.to_dataset(name="flux")
        ds.attrs = dict(obj.attrs)
        ds["flux"].attrs = {}
        obj, variable = ds, "flux"
    if variable is None:
        if "flux" in obj.data_vars:
            variable = "flux"
        else:
            cubes = [k for k, v in obj.data_vars.items() if v.ndim == 3 and k not in ("variance", "ivar", "mask")]
            if len(cubes) != 1:
                raise ValidationError(
                    f"cannot tell which variable is the cube: the 3-D variables are {cubes}; pass variable='name'"
                )
            variable = cubes[0]
    if variable not in obj.data_vars:
        raise ValidationError(f"variable {variable!r} not found; available: {list(obj.data_vars)}")
    flux = obj[variable]
    if flux.ndim != 3:
        raise ValidationError(
            f"a cube must be 3-D (channel, y, x); {variable!r} is {flux.ndim}-D with dims {flux.dims}"
        )
    cdim, ydim, xdim = flux.dims

    channel, channel_units = opts["channel"], opts["channel_units"]
    if channel is None and cdim in obj.coords:
        channel = obj[cdim].values
        if channel_units is None:
            channel_units = obj[cdim].attrs.get("units")
    if channel_units is None:
        channel_units = obj.attrs.get("channel_units")
    channel_type = opts["channel_type"] if opts["channel_type"] is not None else obj.attrs.get("channel_type")

    spacing: dict[str, float] = {}
    for dim in (xdim, ydim):
        if dim in obj.coords and obj[dim].ndim == 1 and obj[dim].size > 1:
            spacing[dim] = abs(uniform_spacing(obj[dim].values, dim))
    if len(spacing) == 2 and not np.isclose(spacing[xdim], spacing[ydim], rtol=1e-6, atol=0):
        raise ValidationError(
            f"pixels must be square: {xdim} spacing {spacing[xdim]!r} differs from {ydim} spacing"
            f" {spacing[ydim]!r}; resample onto square pixels first"
        )
    scale = opts["pixel_scale_kpc"]
    if scale is None:
        scale = obj.attrs.get("pixel_scale_kpc")
    if scale is None and spacing:
        dim = xdim if xdim in spacing else ydim
        coord_units = obj[dim].attrs.get("units")
        if coord_units is None:
            raise UnitsError(
                f"the {dim} coordinate has no units attribute, so the pixel scale is unknown; give"
                " pixel_scale_kpc= or set its units (e.g. 'kpc')"
            )
        try:
            scale = (spacing[dim] * u.Unit(coord_units)).to_value(u.kpc)
        except (ValueError, TypeError, u.UnitConversionError):
            raise UnitsError(
                f"the {dim} coordinate's units {coord_units!r} are not a length; give pixel_scale_kpc="
            ) from None

    def data(name: str) -> Any:
        if name not in obj.data_vars or name == variable:
            return None
        return obj[name].transpose(cdim, ydim, xdim).data

    if opts["variance"] is not None or opts["ivar"] is not None:
        variance, ivar = opts["variance"], opts["ivar"]
    else:
        variance, ivar = data("variance"), data("ivar")
    var_attrs = {"flux": dict(flux.attrs)}
    for name in ("variance", "ivar", "mask"):
        if name in obj.data_vars:
            var_attrs[name] = dict(obj[name].attrs)
    out = _build(
        flux.data,
        channel=channel,
        channel_units=channel_units,
        pixel_scale_kpc=scale,
        channel_type=channel_type,
        variance=variance,
        ivar=ivar,
        mask=data("mask"),
        attrs={**obj.attrs, **(opts["attrs"] or {})},
        chunks=opts["chunks"],
        block_bytes=opts["block_bytes"],
        nonfinite=opts["nonfinite"],
        var_attrs=var_attrs,
        masked_before=obj.attrs.get("nonfinite_policy") == "mask",
        flux_units=opts["flux_units"],
        frame=opts["frame"],
        redshift=opts["redshift"],
    )
    # the resolution the data carry (docs/architecture.md §3): kept, else observe() would add the whole LSF again
    if "lsf_sigma" in obj.coords and obj["lsf_sigma"].dims == (cdim,) and "lsf_sigma" not in out.coords:
        lsf = obj["lsf_sigma"]
        out = out.assign_coords(lsf_sigma=("channel", np.asarray(lsf.values), dict(lsf.attrs)))
    return out


# --------------------------------------------------------------------------- FITS sources






def _open_fits(path: str, opts: dict[str, Any], hdu: int | str | None) -> xr.Dataset:
    for key in ("channel", "channel_units"):
        if opts[key] is not None:
            raise ValidationError(
                f"{key}= cannot be given for a FITS file: the channel axis comes from its header"
            )
    hdu, header = read_fits_header(path, hdu)
    lazy = FitsLazyArray(path, hdu)
    var_attrs: dict[str, dict[str, Any]] = {}
    bunit = str(header.get("BUNIT", "")).strip()
    if bunit:
        var_attrs["flux"] = {"units": bunit}
    if is_tng_header(header):
        data, layout = tng_cube_layout(path, header, lazy, opts["pixel_scale_kpc"], opts["chunks"], opts["block_bytes"])
    else:
        data, layout = lazy, {**wcs_cube_layout(path, header, lazy, opts["pixel_scale_kpc"]), "chunks": opts["chunks"]}
    attrs = {"source": os.path.basename(path), **layout.pop("attrs"), **(opts["attrs"] or {})}
    return _build(
        data,
        **layout,
        channel_type=opts["channel_type"],
        attrs=attrs,
        flux_units=opts["flux_units"],
        frame=opts["frame"],
        redshift=opts["redshift"],
        variance=opts["variance"],
        ivar=opts["ivar"],
        block_bytes=opts["block_bytes"],
        nonfinite=opts["nonfinite"],
        var_attrs=var_attrs,
    )


# --------------------------------------------------------------------------- entry point


def _open_path(path: str, opts: dict[str, Any], variable: str | None, hdu: int | str | None) -> xr.Dataset:
    """A cube file: FITS (TNG or spectral WCS), Zarr (``*.zarr`` or a directory) or netCDF/HDF5."""
    if not os.path.exists(path):
        raise InputFormatError(
            f"cube source {path!r} does not exist; check the path (relative paths start at {os.getcwd()!r})"
        )
    lower = path.lower().rstrip("/\\")
    if lower.endswith(_FITS_SUFFIXES):
        return _open_fits(path, opts, hdu)
    if lower.endswith(".zarr") or os.path.isdir(path):
        try:
            ds = xr.open_zarr(path, consolidated=False, chunks={})
        except Exception as err:
            raise InputFormatError(f"cannot open {path!r} as a Zarr store: {err}") from err
    elif lower.endswith(_NETCDF_SUFFIXES):
        try:
            ds = xr.open_dataset(path, engine="h5netcdf", chunks={})
        except Exception as err:
            raise InputFormatError(
                f"cannot open {path!r} as netCDF/HDF5 (h5netcdf): {err}; is it a complete netCDF4/HDF5 file?"
            ) from err
    else:
        raise InputFormatError(
            f"cannot tell the format of {path!r} from its name; use .fits/.fits.gz (FITS),"
            " .nc/.h5 (netCDF/HDF5) or .zarr (Zarr), or open it yourself and pass the array"
        )
    out = _from_xarray(ds, opts, variable)
    out.encoding["source"] = path
    return out


def open_cube(
    source: Any,
    *,
    channel: Any = None,
    channel_units: str | None = None,
    pixel_scale_kpc: float | None = None,
    channel_type: str | None = None,
    variance: Any = None,
    ivar: Any = None,
    attrs: Mapping[str, Any] | None = None,
    chunks: int | None = None,
    block_bytes: int | None = None,
    nonfinite: str = "raise",
    variable: str | None = None,
    hdu: int | None = None,
    flux_units: str | None = None,
    frame: str | None = None,
    redshift: float | None = None,
) -> xr.Dataset:
    """Open an idealised cube as a labelled, lazy, channel-chunked Dataset.

    Parameters
    ----------
    source : array, xarray object, or path
        A numpy or dask array of shape ``(channel, y, x)`` (with the metadata
        keywords below); an :class:`xarray.Dataset` or ``DataArray`` (its
        coordinates and attrs supply missing metadata: ``channel`` coordinate
        with a ``units`` attribute, ``pixel_scale_kpc`` attribute or ``x``/``y``
        coordinates with length units); or a path to a TNG LOSVD FITS file
        (header keys ``VLIM``, ``DELV``, ``FOV_KPC``; data ``(Ny, Nx, Nv)``), a
        generic FITS cube (numpy order ``(channel, y, x)``, spectral WCS
        ``CTYPE3``/``CRVAL3``/``CDELT3``/``CRPIX3``, linear or ``WAVE-LOG``), a
        netCDF/HDF5 file (``.nc``/``.h5``, read with h5netcdf) or a Zarr store
        (``*.zarr`` or a directory).
    channel : array_like, optional
        Channel centres, strictly increasing, in ``channel_units`` (or an
        astropy Quantity).  Not allowed for FITS files.
    channel_units : str, optional
        Units of ``channel`` (astropy syntax): velocities are converted to
        ``km s-1`` and wavelengths to ``Angstrom``.  Not allowed for FITS files.
    pixel_scale_kpc : float, optional
        Physical size of one (square) pixel, in kpc, > 0.  Overrides what a
        file or xarray object says.
    channel_type : str, optional
        Name of the channel quantity when it is neither a velocity nor a
        wavelength (e.g. ``"age"``); inferred from the units otherwise.
    variance, ivar : array_like, optional
        Per-pixel variance or inverse variance (>= 0), same shape as the
        cube; at most one of them.  For an xarray or file source, giving
        either replaces the source's own ``variance``/``ivar`` variable.
    attrs : mapping, optional
        Extra attributes recorded on the Dataset.
    chunks : int, optional
        Channels per chunk.  Default: as many as fit in ``block_bytes`` (whole stored chunks of a chunked source).
    block_bytes : int, optional
        Memory budget for one channel block in bytes (default 64 MiB); it
        must hold at least one channel plane.
    nonfinite : {"raise", "mask"}
        Policy for NaN/inf values (see the module docstring): ``"raise"``
        (immediately for numpy data, at compute time for lazy data) or
        ``"mask"`` (values set to 0 and flagged in a ``mask`` variable).
    variable : str, optional
        Which data variable of a Dataset/file is the cube (default ``flux`` or
        the only 3-D variable).
    hdu : int, optional
        FITS HDU holding the cube (default: the first 3-D image).
    flux_units : str, optional
        Units of the flux (astropy syntax), recorded as ``flux.attrs["units"]``;
        overrides a FITS ``BUNIT`` or the source's ``units`` attribute.  They
        decide the photometry of :func:`rifs_xr.observe` (see
        :mod:`rifs_xr.photometry`): a luminosity (density) per pixel
        (``"Lsun Angstrom-1"``), a surface brightness (``"... arcsec-2"``,
        ``"... sr-1"``), an observed flux, or a mass / unknown (values kept).
    frame : {"rest", "observed"}, optional
        Wavelength cubes only: whether the wavelengths (and per-Angstrom
        densities) are rest-frame or observed-frame.  Default: the source's
        ``frame`` attribute, or a FITS ``SPECSYS`` (``'SOURCE'`` = rest, any
        other value = observed); unknown otherwise, and then
        :func:`rifs_xr.observe` asks for it.
    redshift : float, optional
        With ``frame="observed"``: the redshift at which the cube is observed
        (FITS ``ZSOURCE``); ``observe`` refuses another redshift.
        ``frame="rest"`` means redshift 0.

    Returns
    -------
    xarray.Dataset
        ``flux`` (+ ``variance``/``ivar``/``mask``) with dims ``(channel, y, x)``.

    Raises
    ------
    ValidationError, UnitsError, InputFormatError
        For anything that is not a valid cube, before any data are read
        (non-finite or negative-variance values in lazy data: when computed).

    Examples
    --------
    >>> import numpy as np
    >>> cube = open_cube(np.ones((5, 4, 4)), channel=[-8, -4, 0, 4, 8],
    ...                  channel_units="km/s", pixel_scale_kpc=0.2, chunks=2)
    >>> cube.flux.dims, cube.flux.data.chunks[0], cube.attrs["channel_type"]
    (('channel', 'y', 'x'), (2, 2, 1), 'velocity')
    >>> cube.x.values
    array([-0.3, -0.1,  0.1,  0.3])
    """
    opts: dict[str, Any] = dict(
        channel=channel, channel_units=channel_units, pixel_scale_kpc=pixel_scale_kpc, channel_type=channel_type,
        variance=variance, ivar=ivar, attrs=attrs, chunks=chunks, block_bytes=block_bytes, nonfinite=nonfinite,
        flux_units=flux_units, frame=frame, redshift=redshift,
    )
    one_of("nonfinite", nonfinite, _NONFINITE_POLICIES)
    if isinstance(source, (xr.Dataset, xr.DataArray)):
        return _from_xarray(source, opts, variable)
    if isinstance(source, (str, os.PathLike)):
        return _open_path(os.fspath(source), opts, variable, hdu)
    if isinstance(source, da.Array) or isinstance(source, (np.ndarray, list, tuple)) or hasattr(source, "__array__"):
        return _build(source, mask=None, **opts)
    raise ValidationError(
        f"cannot open a cube from a {type(source).__name__}; give an array, an xarray object, or a file path"
    )
