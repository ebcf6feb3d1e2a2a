"""Input cubes as labelled, lazily loaded, channel-chunked xarray Datasets.

:func:`open_cube` is the single entry point.  Whatever the source (a numpy or
dask array with metadata, an xarray object, a TNG LOSVD FITS file, a generic
FITS cube with a spectral WCS, a netCDF/HDF5 file or a Zarr store) it returns
the same thing:

* data variable ``flux`` with dims ``(channel, y, x)`` and, when given,
  ``variance`` or ``ivar``;
* coordinate ``channel`` in km s-1 (velocity cubes), Angstrom (wavelength
  cubes) or the units of another named quantity; ``x`` and ``y`` pixel
  centres in kpc measured from the field centre, ``x[j] = (j + 0.5 - nx/2) p``;
* attrs ``pixel_scale_kpc``, ``channel_type`` and ``channel_units``;
* dask-backed, chunked over ``channel`` only (spatial axes whole), nothing
  read or computed until asked.

Validation happens before anything is computed.  Non-finite values cannot be
found without reading the data, so they follow an explicit policy
(``nonfinite=``): ``"raise"`` (default) checks in-memory arrays at once and
lazy arrays when their blocks are computed (the error then names the first
offending channel), ``"mask"`` replaces them with 0 and adds a boolean
``mask`` variable (True = invalid pixel-channel) that later stages honour.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import astropy.units as u
import dask.array as da
import numpy as np
import xarray as xr

from ._dask import resolve_channel_chunks
from ._validate import one_of, positive
from .errors import InputFormatError, UnitsError, ValidationError

__all__ = ["open_cube", "channel_kind", "CHANNEL_UNITS", "FitsLazyArray"]

#: Canonical units of the channel axis for the two physical channel types.
CHANNEL_UNITS: dict[str, str] = {"velocity": "km s-1", "wavelength": "Angstrom"}

_NONFINITE_POLICIES = ("raise", "mask")
_FITS_SUFFIXES = (".fits", ".fit", ".fts", ".fits.gz", ".fit.gz")
_NETCDF_SUFFIXES = (".nc", ".nc4", ".h5", ".hdf5", ".he5", ".cdf")


def _parse_unit(text: Any, name: str) -> u.UnitBase:
    if text is None or (isinstance(text, str) and not text.strip()):
        raise UnitsError(
            f"{name} is missing: give the units of the channel axis, e.g. 'km s-1' for velocity"
            " or 'Angstrom' for wavelength"
        )
    try:
        return u.Unit(text)
    except (ValueError, TypeError):
        raise UnitsError(
            f"{name}={text!r} is not a unit astropy understands; use e.g. 'km s-1', 'Angstrom', 'nm'"
        ) from None


def channel_kind(channel_units: str) -> str | None:
    """Physical type of a channel unit: ``"velocity"``, ``"wavelength"`` or None.

    Examples
    --------
    >>> channel_kind("km/s"), channel_kind("nm"), channel_kind("Gyr")
    ('velocity', 'wavelength', None)
    """
    unit = _parse_unit(channel_units, "channel_units")
    if unit.is_equivalent(u.km / u.s):
        return "velocity"
    if unit.is_equivalent(u.AA):
        return "wavelength"
    return None


def _normalise_channel(
    channel: Any, channel_units: Any, channel_type: str | None, n_channel: int
) -> tuple[np.ndarray, str, str]:
    """Validate the channel axis and convert it to canonical units."""
    if channel is None:
        raise ValidationError(
            "channel is missing: give the 1-D channel centres (e.g. velocities in km s-1) with channel="
        )
    try:
        values = np.asarray(channel, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError(f"channel must be numeric channel centres, got {type(channel).__name__}") from None
    if values.ndim != 1 or values.size != n_channel:
        raise ValidationError(
            f"channel must be 1-D with one centre per channel ({n_channel}), got shape {values.shape}"
        )
    if not np.all(np.isfinite(values)):
        raise ValidationError("channel centres must be finite; found NaN or inf")
    if n_channel > 1:
        steps = np.diff(values)
        if np.any(steps == 0):
            k = int(np.flatnonzero(steps == 0)[0])
            raise ValidationError(
                f"channel coordinates are duplicated (channel {k} and {k + 1} are both {values[k]!r});"
                " channel centres must be strictly increasing"
            )
        if np.any(steps < 0):
            hint = " (it is descending: reverse the cube with cube[::-1] and the channels)" if np.all(steps < 0) else ""
            raise ValidationError(f"channel coordinates must be strictly increasing{hint}")
    unit = _parse_unit(channel_units, "channel_units")
    kind = channel_kind(str(unit)) if unit != u.dimensionless_unscaled else None
    if kind is not None:
        if channel_type is not None and channel_type != kind:
            raise UnitsError(
                f"channel_type={channel_type!r} contradicts channel_units={channel_units!r}, which is a {kind}"
            )
        canonical = CHANNEL_UNITS[kind]
        values = (values * unit).to_value(u.Unit(canonical))
        return values, kind, canonical
    if channel_type is None or channel_type in CHANNEL_UNITS:
        raise UnitsError(
            f"channel_units={channel_units!r} is neither a velocity nor a wavelength; for another"
            " quantity (age, metallicity...) also give channel_type='<name of the quantity>'"
        )
    return values, str(channel_type), unit.to_string()


class FitsLazyArray:
    """A picklable, lazily read view of one FITS image HDU.

    Each ``__getitem__`` opens the file (memory-mapped when uncompressed),
    slices, and closes it, so the array can travel to dask workers and no
    more than the requested slice is read.

    Examples
    --------
    >>> import tempfile, os
    >>> from astropy.io import fits
    >>> path = os.path.join(tempfile.mkdtemp(), "c.fits")
    >>> fits.PrimaryHDU(np.arange(24, dtype="f4").reshape(2, 3, 4)).writeto(path)
    >>> FitsLazyArray(path)[1, 0, :2]
    array([12., 13.], dtype=float32)
    """

    def __init__(self, path: str | os.PathLike, hdu: int | str = 0):
        from astropy.io import fits

        self.path = os.fspath(path)
        self.hdu = hdu
        with fits.open(self.path, memmap=True) as hdul:
            header = hdul[hdu].header
            naxis = header.get("NAXIS", 0)
            if naxis == 0:
                raise InputFormatError(f"FITS HDU {hdu!r} of {self.path} holds no image data")
            self.shape = tuple(int(header[f"NAXIS{k}"]) for k in range(naxis, 0, -1))
            bitpix = header["BITPIX"]
            scaled = "BSCALE" in header or "BZERO" in header
            self.dtype = np.dtype(
                {8: "u1", 16: "i2", 32: "i4", 64: "i8", -32: "f4", -64: "f8"}[bitpix] if not scaled else "f8"
            ).newbyteorder("=")
        self.ndim = len(self.shape)

    def __getitem__(self, key):
        from astropy.io import fits

        with fits.open(self.path, memmap=True) as hdul:
            data = hdul[self.hdu].data
            if data is None or data.shape != self.shape:
                raise InputFormatError(
                    f"FITS file {self.path} changed or is truncated: HDU {self.hdu!r} has shape"
                    f" {None if data is None else data.shape}, expected {self.shape}"
                )
            return np.array(data[key], dtype=self.dtype)


def _check_finite_block(block: np.ndarray, name: str, block_info=None) -> np.ndarray:
    if not np.all(np.isfinite(block)):
        where = ""
        if block_info is not None:
            start = block_info[0]["array-location"][0][0]
            bad = np.flatnonzero(~np.isfinite(block).reshape(block.shape[0], -1).all(axis=1))
            where = f" (channel {start + int(bad[0])})"
        raise ValidationError(
            f"{name} contains NaN or inf{where}; clean the input or open it with nonfinite='mask'"
            " to treat those values as masked"
        )
    return block


def _check_variance_block(block: np.ndarray, name: str) -> np.ndarray:
    if np.any(block < 0):
        raise ValidationError(f"{name} has negative values ({float(np.nanmin(block))!r}); variance must be >= 0")
    return block


def _as_dask(array: Any, chunk_channels: int) -> da.Array:
    if isinstance(array, da.Array):
        return array.rechunk({0: chunk_channels, 1: -1, 2: -1})
    if isinstance(array, FitsLazyArray):
        return da.from_array(array, chunks=(chunk_channels, -1, -1), asarray=False, meta=np.array((), array.dtype))
    return da.from_array(np.asarray(array), chunks=(chunk_channels, -1, -1))


def _validate_variable(
    name: str, array: da.Array, eager: np.ndarray | None, policy: str, is_variance: bool
) -> da.Array:
    """Apply the non-finite policy and the sign check, eagerly when the data are in memory."""
    if eager is not None:
        if policy == "raise" and not np.all(np.isfinite(eager)):
            bad = int(np.count_nonzero(~np.isfinite(eager)))
            channel = int(np.flatnonzero(~np.isfinite(eager).reshape(eager.shape[0], -1).all(axis=1))[0])
            raise ValidationError(
                f"{name} contains {bad} NaN or inf values (first in channel {channel}); clean the input"
                " or pass nonfinite='mask' to treat them as masked"
            )
        if is_variance and np.any(np.asarray(eager) < 0):
            raise ValidationError(
                f"{name} has negative values (minimum {float(np.nanmin(eager))!r}); variance must be >= 0"
            )
        return array
    if policy == "raise":
        array = array.map_blocks(_check_finite_block, name, dtype=array.dtype)
    if is_variance:
        array = array.map_blocks(_check_variance_block, name, dtype=array.dtype)
    return array


def _build(
    flux: Any,
    *,
    channel: Any,
    channel_units: Any,
    pixel_scale_kpc: Any,
    channel_type: str | None,
    variance: Any,
    ivar: Any,
    mask: Any,
    attrs: Mapping[str, Any] | None,
    chunks: int | None,
    block_bytes: int | None,
    nonfinite: str,
) -> xr.Dataset:
    policy = one_of("nonfinite", nonfinite, _NONFINITE_POLICIES)
    shape = tuple(getattr(flux, "shape", ()))
    if len(shape) != 3:
        raise ValidationError(
            f"a cube must be 3-D (channel, y, x); got {len(shape)}-D data of shape {shape}"
        )
    if min(shape) < 1:
        raise ValidationError(f"a cube must have at least one channel and one pixel, got shape {shape}")
    if variance is not None and ivar is not None:
        raise ValidationError("give either variance= or ivar=, not both")
    scale = positive("pixel_scale_kpc", pixel_scale_kpc, unit="kpc") if pixel_scale_kpc is not None else None
    if scale is None:
        raise ValidationError("pixel_scale_kpc is missing: give the physical size of one pixel in kpc")
    values, kind, units = _normalise_channel(channel, channel_units, channel_type, shape[0])
    dtype = np.dtype(getattr(flux, "dtype", np.float64))
    if not np.issubdtype(dtype, np.floating):
        dtype = np.dtype(np.float64)
    size = resolve_channel_chunks(chunks, shape[0], shape[1], shape[2], dtype.itemsize, block_bytes=block_bytes)

    def prepare(name: str, array: Any, is_variance: bool) -> da.Array:
        if tuple(getattr(array, "shape", ())) != shape:
            raise ValidationError(f"{name} must have the shape of flux {shape}, got {getattr(array, 'shape', None)}")
        eager = np.asarray(array) if isinstance(array, np.ndarray) else None
        lazy = _as_dask(array, size)
        if not np.issubdtype(lazy.dtype, np.floating):
            lazy = lazy.astype(np.float64)
        return _validate_variable(name, lazy, eager, policy, is_variance)

    data_vars: dict[str, Any] = {}
    flux_lazy = prepare("flux", flux, False)
    extra = {"variance": variance, "ivar": ivar}
    lazies = {name: prepare(name, arr, True) for name, arr in extra.items() if arr is not None}
    if policy == "mask":
        invalid = ~da.isfinite(flux_lazy)
        for name, lazy in lazies.items():
            invalid = invalid | ~da.isfinite(lazy)
        if mask is not None:
            invalid = invalid | _as_dask(mask, size).astype(bool)
        flux_lazy = da.where(invalid, 0, flux_lazy).astype(flux_lazy.dtype)
        lazies = {name: da.where(invalid, 0, lazy).astype(lazy.dtype) for name, lazy in lazies.items()}
        data_vars["mask"] = (("channel", "y", "x"), invalid, {"long_name": "invalid pixel-channel (True = masked)"})
    elif mask is not None:
        data_vars["mask"] = (("channel", "y", "x"), _as_dask(mask, size).astype(bool), {"long_name": "invalid pixel-channel (True = masked)"})
    data_vars["flux"] = (("channel", "y", "x"), flux_lazy, {})
    for name, lazy in lazies.items():
        data_vars[name] = (("channel", "y", "x"), lazy, {})

    ny, nx = shape[1], shape[2]
    coords = {
        "channel": ("channel", values, {"units": units, "long_name": kind}),
        "y": ("y", (np.arange(ny) + 0.5 - ny / 2) * scale, {"units": "kpc", "long_name": "offset from field centre along rows"}),
        "x": ("x", (np.arange(nx) + 0.5 - nx / 2) * scale, {"units": "kpc", "long_name": "offset from field centre along columns"}),
    }
    out_attrs = dict(attrs or {})
    out_attrs.update({"pixel_scale_kpc": scale, "channel_type": kind, "channel_units": units, "nonfinite_policy": policy})
    ds = xr.Dataset(data_vars, coords=coords, attrs=out_attrs)
    # keep order: flux first
    return ds[["flux", *[v for v in ds.data_vars if v != "flux"]]]


def _spacing(coord: np.ndarray, name: str) -> float:
    steps = np.diff(np.asarray(coord, dtype=float))
    if steps.size == 0:
        raise ValidationError(f"cannot infer the pixel scale from a single {name} coordinate; give pixel_scale_kpc=")
    if not np.allclose(steps, steps[0], rtol=1e-6, atol=0):
        raise ValidationError(
            f"pixels must be uniform: {name} spacing varies from {steps.min()!r} to {steps.max()!r};"
            " resample onto a regular grid first"
        )
    return float(steps[0])


def _from_xarray(obj: xr.Dataset | xr.DataArray, kw: dict[str, Any]) -> xr.Dataset:
    if isinstance(obj, xr.DataArray):
        name = obj.name or "flux"
        obj = obj.to_dataset(name="flux" if name not in ("flux",) else name)
    variable = kw.pop("variable", None)
    if variable is None:
        if "flux" in obj.data_vars:
            variable = "flux"
        else:
            cubes = [k for k, v in obj.data_vars.items() if v.ndim == 3]
            if len(cubes) != 1:
                raise ValidationError(
                    f"cannot tell which variable is the cube: 3-D variables are {cubes}; pass variable='name'"
                )
            variable = cubes[0]
    if variable not in obj.data_vars:
        raise ValidationError(f"variable {variable!r} not found; available: {list(obj.data_vars)}")
    flux = obj[variable]
    if flux.ndim != 3:
        raise ValidationError(f"a cube must be 3-D (channel, y, x); {variable!r} has dims {flux.dims}")
    cdim, ydim, xdim = flux.dims
    attrs = {k: v for k, v in obj.attrs.items() if k not in ("pixel_scale_kpc", "channel_type", "channel_units", "nonfinite_policy")}
    channel = kw.pop("channel", None)
    channel_units = kw.pop("channel_units", None)
    if channel is None and cdim in obj.coords:
        channel = obj[cdim].values
    if channel_units is None:
        channel_units = obj[cdim].attrs.get("units") if cdim in obj.coords else None
        channel_units = channel_units or obj.attrs.get("channel_units")
    channel_type = kw.pop("channel_type", None) or obj.attrs.get("channel_type")
    scale = kw.pop("pixel_scale_kpc", None) or obj.attrs.get("pixel_scale_kpc")
    if xdim in obj.coords and ydim in obj.coords and obj[xdim].size > 1 and obj[ydim].size > 1:
        sx, sy = _spacing(obj[xdim].values, xdim), _spacing(obj[ydim].values, ydim)
        if not np.isclose(abs(sx), abs(sy), rtol=1e-6):
            raise ValidationError(f"pixels must be square: x spacing {sx!r} differs from y spacing {sy!r}")
        xunits = obj[xdim].attrs.get("units")
        if scale is None and xunits is not None:
            try:
                scale = (abs(sx) * u.Unit(xunits)).to_value(u.kpc)
            except (ValueError, u.UnitConversionError):
                raise UnitsError(f"x coordinate units {xunits!r} are not a length; give pixel_scale_kpc=") from None
    def data(name: str) -> Any:
        if name not in obj.data_vars:
            return None
        return obj[name].transpose(cdim, ydim, xdim).data
    return _build(
        flux.data,
        channel=channel,
        channel_units=channel_units,
        pixel_scale_kpc=scale,
        channel_type=channel_type,
        variance=kw.pop("variance", None) if "variance" in kw else data("variance"),
        ivar=kw.pop("ivar", None) if "ivar" in kw else data("ivar"),
        mask=data("mask"),
        attrs={**attrs, **(kw.pop("attrs", None) or {})},
        **kw,
    )


def _is_tng_header(header) -> bool:
    return all(key in header for key in ("VLIM", "DELV", "FOV_KPC"))


def _open_fits(path: str, kw: dict[str, Any]) -> xr.Dataset:
    from astropy.io import fits

    try:
        with fits.open(path, memmap=True) as hdul:
            hdu_index = kw.pop("hdu", None)
            if hdu_index is None:
                hdu_index = next((i for i, h in enumerate(hdul) if getattr(h, "data", None) is not None and h.header.get("NAXIS", 0) == 3), None)
            if hdu_index is None:
                raise InputFormatError(f"{path}: no 3-D image HDU found; a cube must have NAXIS = 3")
            header = hdul[hdu_index].header.copy()
    except OSError as err:
        raise InputFormatError(f"cannot read FITS file {path}: {err}; is it a complete FITS file?") from None
    if header.get("NAXIS", 0) != 3:
        raise InputFormatError(f"{path}: HDU {hdu_index} is {header.get('NAXIS', 0)}-D; a cube must have NAXIS = 3")
    lazy = FitsLazyArray(path, hdu_index)
    attrs = {"source": os.path.basename(path)}
    if _is_tng_header(header):
        ny, nx, nv = lazy.shape
        npix = int(header.get("NPIXEL", nx))
        nvax = int(header.get("NVAXEL", nv))
        if (ny, nx) != (npix, npix) or nv != nvax:
            raise InputFormatError(
                f"{path}: TNG LOSVD data must have numpy shape (Ny, Nx, Nv) = ({npix}, {npix}, {nvax}) from"
                f" NPIXEL/NVAXEL, got {lazy.shape}; the axes are in the wrong order"
            )
        vlim, delv, fov = float(header["VLIM"]), float(header["DELV"]), float(header["FOV_KPC"])
        channel = -vlim + delv / 2 + np.arange(nv) * delv
        for key in ("SUBID", "SNAPNUM", "AXIS", "PARTTYPE", "FOVSIZE", "FOVUNIT", "FOV_KPC", "VLIM", "DELV"):
            if key in header:
                value = header[key]
                attrs[f"tng_{key.lower()}"] = value if not isinstance(value, bool) else int(value)
        if "FOVSIZE" in header and float(header["FOVSIZE"]) > 0:
            attrs["r_half_kpc"] = fov / float(header["FOVSIZE"])
        attrs["format"] = "tng-losvd"
        size_chunks = kw.pop("chunks", None)
        scale = fov / nx
        nch = resolve_channel_chunks(size_chunks, nv, ny, nx, lazy.dtype.itemsize, block_bytes=kw.get("block_bytes"))
        arr = da.from_array(lazy, chunks=(-1, -1, nch), asarray=False, meta=np.array((), lazy.dtype)).transpose(2, 0, 1)
        return _build(
            arr,
            channel=channel,
            channel_units="km s-1",
            pixel_scale_kpc=kw.pop("pixel_scale_kpc", None) or scale,
            channel_type="velocity",
            variance=kw.pop("variance", None),
            ivar=kw.pop("ivar", None),
            mask=None,
            attrs={**attrs, **(kw.pop("attrs", None) or {})},
            chunks=nch,
            **kw,
        )
    # generic cube with a spectral WCS on axis 3
    from astropy.wcs import WCS

    ctype = str(header.get("CTYPE3", "")).strip().upper()
    if not ctype:
        raise InputFormatError(
            f"{path}: no CTYPE3 in the header, so the channel axis is unknown; FITS cubes need"
            " CTYPE3/CRVAL3/CDELT3/CRPIX3 (numpy order (channel, y, x))"
        )
    try:
        wcs = WCS(header, naxis=[3])
        n_channel = lazy.shape[0]
        world = wcs.all_pix2world(np.arange(n_channel, dtype=float), 0)[0]
        unit = u.Unit(wcs.wcs.cunit[0]) if str(wcs.wcs.cunit[0]) else None
    except Exception as err:  # astropy raises many types for bad WCS
        raise InputFormatError(f"{path}: cannot interpret the spectral WCS of axis 3 ({err})") from None
    if unit is None:
        unit = u.m if ctype.startswith(("WAVE", "AWAV")) else (u.m / u.s if ctype.startswith(("VELO", "VRAD", "VOPT")) else None)
    if unit is None:
        raise InputFormatError(f"{path}: CTYPE3={ctype!r} has no CUNIT3; cannot tell the channel units")
    attrs.update({"format": "fits", "ctype3": ctype})
    scale = kw.pop("pixel_scale_kpc", None)
    if scale is None:
        cunit1 = str(header.get("CUNIT1", "")).strip()
        cdelt1 = header.get("CDELT1", header.get("CD1_1"))
        if cunit1 and cdelt1 is not None:
            try:
                scale = abs(float(cdelt1)) * u.Unit(cunit1).to(u.kpc)
            except (ValueError, u.UnitConversionError):
                scale = None
    if scale is None:
        raise ValidationError(
            f"{path}: the header gives no physical pixel scale (CDELT1 with CUNIT1 in kpc); pass pixel_scale_kpc="
        )
    return _build(
        lazy,
        channel=world,
        channel_units=unit.to_string(),
        pixel_scale_kpc=scale,
        channel_type=kw.pop("channel_type", None),
        variance=kw.pop("variance", None),
        ivar=kw.pop("ivar", None),
        mask=None,
        attrs={**attrs, **(kw.pop("attrs", None) or {})},
        **kw,
    )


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
) -> xr.Dataset:
    """Open an idealised cube as a labelled, lazy, channel-chunked Dataset.

    Parameters
    ----------
    source : array, xarray object, or path
        A numpy or dask array of shape ``(channel, y, x)`` (with the metadata
        keywords below); an :class:`xarray.Dataset` or ``DataArray`` (its
        coordinates and attrs supply missing metadata); or a path to a TNG
        LOSVD FITS file (header keys ``VLIM``, ``DELV``, ``FOV_KPC``; data
        ``(Ny, Nx, Nv)``), a generic FITS cube (numpy order ``(channel, y,
        x)``, spectral WCS ``CTYPE3``/``CRVAL3``/``CDELT3``/``CRPIX3``, linear
        or ``WAVE-LOG``), a netCDF/HDF5 file (read with h5netcdf) or a Zarr
        store (``*.zarr`` or a directory).
    channel : array_like, optional
        Channel centres, strictly increasing, in ``channel_units``.
    channel_units : str, optional
        Units of ``channel`` (astropy syntax): velocities are converted to
        ``km s-1`` and wavelengths to ``Angstrom``.
    pixel_scale_kpc : float, optional
        Physical size of one (square) pixel, in kpc.
    channel_type : str, optional
        Name of the channel quantity when it is neither a velocity nor a
        wavelength (e.g. ``"age"``); inferred from the units otherwise.
    variance, ivar : array_like, optional
        Per-pixel variance or inverse variance, same shape as the cube.
    attrs : mapping, optional
        Extra attributes recorded on the Dataset.
    chunks : int, optional
        Channels per chunk.  Default: as many as fit in ``block_bytes``.
    block_bytes : int, optional
        Memory budget for one channel block in bytes (default 64 MiB).
    nonfinite : {"raise", "mask"}
        Policy for NaN/inf values (see the module docstring).
    variable : str, optional
        Which data variable of a Dataset/file is the cube (default ``flux`` or
        the only 3-D variable).
    hdu : int, optional
        FITS HDU holding the cube (default: the first 3-D image).

    Returns
    -------
    xarray.Dataset
        ``flux`` (+ ``variance``/``ivar``/``mask``) with dims ``(channel, y, x)``.

    Raises
    ------
    ValidationError, UnitsError, InputFormatError
        For anything that is not a valid cube, before any data are read.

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
    kw: dict[str, Any] = {
        "channel": channel,
        "channel_units": channel_units,
        "pixel_scale_kpc": pixel_scale_kpc,
        "channel_type": channel_type,
        "variance": variance,
        "ivar": ivar,
        "attrs": attrs,
        "chunks": chunks,
        "block_bytes": block_bytes,
        "nonfinite": nonfinite,
    }
    if isinstance(source, (xr.Dataset, xr.DataArray)):
        kw = {k: v for k, v in kw.items() if v is not None}
        kw.setdefault("nonfinite", "raise")
        if variable is not None:
            kw["variable"] = variable
        return _from_xarray(source, kw)
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
        if not os.path.exists(path):
            raise InputFormatError(f"cube source {path!r} does not exist")
        lower = path.lower().rstrip("/")
        if lower.endswith(_FITS_SUFFIXES):
            kw = {k: v for k, v in kw.items() if v is not None or k in ("variance", "ivar")}
            kw.setdefault("nonfinite", "raise")
            if hdu is not None:
                kw["hdu"] = hdu
            for key in ("channel", "channel_units"):
                if kw.pop(key, None) is not None:
                    raise ValidationError(f"{key}= cannot be given for a FITS file: the channel axis comes from its header")
            return _open_fits(path, kw)
        if lower.endswith(".zarr") or os.path.isdir(path):
            try:
                ds = xr.open_zarr(path, consolidated=False, chunks={})
            except Exception as err:
                raise InputFormatError(f"cannot open {path!r} as a Zarr store: {err}") from None
        elif lower.endswith(_NETCDF_SUFFIXES):
            try:
                ds = xr.open_dataset(path, engine="h5netcdf", chunks={})
            except Exception as err:
                raise InputFormatError(f"cannot open {path!r} as netCDF/HDF5: {err}") from None
        else:
            raise InputFormatError(
                f"cannot tell the format of {path!r} from its name; use .fits/.fits.gz, .nc/.h5, or .zarr"
            )
        kw = {k: v for k, v in kw.items() if v is not None}
        kw.setdefault("nonfinite", "raise")
        if variable is not None:
            kw["variable"] = variable
        ds.attrs.setdefault("source", os.path.basename(path.rstrip("/")))
        return _from_xarray(ds, kw)
    if isinstance(source, (np.ndarray, da.Array)) or hasattr(source, "__array__"):
        array = source if isinstance(source, da.Array) else np.asarray(source)
        if not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
            raise ValidationError(f"cube data must be numeric, got dtype {array.dtype}")
        return _build(array, mask=None, **kw)
    raise ValidationError(
        f"cannot open a cube from a {type(source).__name__}; give an array, an xarray object, or a file path"
    )
