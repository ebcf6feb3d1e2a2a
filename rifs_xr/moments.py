"""Lazy LOSVD moment maps of velocity cubes (paper eq. 1-3).

:func:`moments` reduces a cube with a velocity channel axis to three maps:
surface density, mean line-of-sight velocity and velocity dispersion.  It
builds only lazy xarray/dask reductions over ``channel`` (nothing is
computed until the caller asks), using one pass over the data with
velocities shifted by a reference (the middle of the channel range) to avoid
cancellation.  The numpy reference implementation is
:func:`rifs_xr.kernels.moments.losvd_moments`.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from .errors import UnitsError, ValidationError

__all__ = ["moments"]

_KMS = "km s-1"


def _parse_unit(text: str):
    import astropy.units as u

    try:
        return u.Unit(text)
    except (ValueError, TypeError):
        try:
            return u.Unit(text, format="fits")
        except (ValueError, TypeError):
            return None


def _velocity_kms(cube: xr.Dataset) -> np.ndarray:
    """Channel centres converted to km/s, or raise explaining that a velocity axis is needed."""
    import astropy.units as u

    if "channel" not in cube.coords:
        raise ValidationError(
            "moments need a velocity channel axis, but the cube has no 'channel' coordinate;"
            " build the cube with rifs_xr.cube.open_cube(..., channel=<velocities>, channel_units='km s-1')"
        )
    chan = cube["channel"]
    ctype = cube.attrs.get("channel_type")
    units = chan.attrs.get("units", cube.attrs.get("channel_units"))
    unit = _parse_unit(str(units)) if units is not None else None
    is_velocity_unit = unit is not None and unit.is_equivalent(u.km / u.s)
    if ctype == "velocity":
        if units is None:
            factor = 1.0  # velocity cubes without units are taken to be in km s-1
        elif not is_velocity_unit:
            raise UnitsError(
                f"the cube says channel_type='velocity' but its channel units are {units!r}, which do not"
                " convert to km s-1; fix the 'units' attribute of the channel coordinate (e.g. 'km s-1')"
            )
        else:
            factor = float(unit.to(u.km / u.s))
    elif is_velocity_unit:
        factor = float(unit.to(u.km / u.s))
    else:
        raise ValidationError(
            "moments need a velocity channel axis (channel_type='velocity' or channel units convertible to"
            f" km s-1); got channel_type={ctype!r} and channel units={units!r}. Moments of wavelength or"
            " other channels are not defined: convert the channel axis to line-of-sight velocity first"
        )
    vel = np.asarray(chan.values, dtype=np.float64) * factor
    if vel.ndim != 1 or not np.all(np.isfinite(vel)):
        raise ValidationError(
            f"channel velocities must be a finite 1-D coordinate, got shape {vel.shape} with"
            f" {int(np.count_nonzero(~np.isfinite(vel)))} non-finite values; fix the channel coordinate"
        )
    return vel


def _pixel_area(cube: xr.Dataset) -> tuple[float, str]:
    """Spaxel area and its unit: arcsec**2 for observed cubes, kpc**2 for physical ones."""
    xunits = cube["x"].attrs.get("units") if "x" in cube.coords else None
    attrs = cube.attrs
    if xunits == "arcsec" or (xunits is None and "spaxel_arcsec" in attrs):
        key, unit = "spaxel_arcsec", "arcsec"
    elif xunits == "kpc" or (xunits is None and "pixel_scale_kpc" in attrs):
        key, unit = "pixel_scale_kpc", "kpc"
    else:
        raise ValidationError(
            f"cannot tell the spaxel size: x coordinate units are {xunits!r} (expected 'kpc' or 'arcsec')"
            " and the cube has neither a 'pixel_scale_kpc' nor a 'spaxel_arcsec' attribute; build the cube"
            " with rifs_xr.cube.open_cube or set one of these attributes"
        )
    if key in attrs:
        scale = attrs[key]
    else:
        xs = np.asarray(cube["x"].values, dtype=np.float64)
        if xs.size < 2:
            raise ValidationError(
                f"the cube has x in {unit} but no {key!r} attribute and fewer than two x pixels;"
                f" set cube.attrs[{key!r}] to the spaxel size in {unit}"
            )
        scale = float(np.median(np.abs(np.diff(xs))))
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise ValidationError(f"cube attribute {key!r} must be a number in {unit}, got {scale!r}") from None
    if not (np.isfinite(scale) and scale > 0):
        raise ValidationError(f"cube attribute {key!r} must be a finite number > 0 {unit}, got {scale!r}")
    return scale * scale, unit


def _block_sums(block: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """``sum m``, ``sum m dv``, ``sum m dv**2``, ``sum m**2`` over the first axis of one channel block.

    Returns shape ``(4, 1, *rest)`` (one partial sum per block, to be added over blocks).
    """
    w = dv.reshape((-1,) + (1,) * (block.ndim - 1))
    weighted = block * w
    sums = [block.sum(axis=0), weighted.sum(axis=0), (weighted * w).sum(axis=0), (block * block).sum(axis=0)]
    return np.stack(sums)[:, None]


def _channel_sums(m: xr.DataArray, dv: xr.DataArray) -> tuple[xr.DataArray, ...]:
    """The four channel sums of the moments, in one pass over the data.

    For dask-backed data every channel block is reduced by one task to its
    four partial sums, so each block is read once and freed at once (four
    separate reductions would make dask hold every block until all four had
    seen it: the whole cube in memory).
    """
    rest = [d for d in m.dims if d != "channel"]
    data = m.transpose("channel", *rest).data
    coords = {k: c for k, c in m.coords.items() if "channel" not in c.dims}
    if isinstance(data, np.ndarray) or not hasattr(data, "chunks"):
        totals = _block_sums(np.asarray(data), np.asarray(dv.values))[:, 0]
    else:
        import dask.array as da

        dv_lazy = da.from_array(np.asarray(dv.values, dtype=np.float64), chunks=(data.chunks[0],))
        index = tuple(range(1, data.ndim))
        parts = da.blockwise(
            _block_sums, (-1, 0) + index, data, (0,) + index, dv_lazy, (0,),
            new_axes={-1: 4}, adjust_chunks={0: 1}, dtype=np.float64, meta=np.empty((0,) * (data.ndim + 1)),
        )
        totals = parts.sum(axis=1)
    return tuple(xr.DataArray(totals[i], dims=rest, coords=coords) for i in range(4))


def moments(cube: xr.Dataset, *, variable: str = "flux") -> xr.Dataset:
    """Surface density, mean velocity and dispersion maps of a velocity cube (lazy).

    With ``m_k`` the values of ``variable`` in channel ``k`` at channel
    velocity ``v_k`` (paper eq. 1-3):
    ``surface_density = V1 / pixel_area`` with ``V1 = sum_k m_k``;
    ``velocity = sum_k m_k v_k / V1``;
    ``dispersion**2 = V1 / (V1**2 - V2) * sum_k m_k (v_k - velocity)**2`` with
    ``V2 = sum_k m_k**2``.  The sums are lazy xarray reductions over
    ``channel``; for a dask-backed cube nothing is computed until the result
    is (``.compute()``, ``.load()``, plotting, writing).

    Parameters
    ----------
    cube : xarray.Dataset
        Cube with a ``channel`` dimension that is a line-of-sight velocity:
        ``attrs["channel_type"] == "velocity"`` or channel units (coordinate
        attribute ``units`` or cube attribute ``channel_units``) convertible
        to km s-1 (e.g. ``"km s-1"``, ``"m s-1"``).  Physical cubes have x, y
        in kpc and attribute ``pixel_scale_kpc`` (kpc); observed
        (reconstructed) cubes have x, y in arcsec and attribute
        ``spaxel_arcsec`` (arcsec).
    variable : str, optional
        Data variable holding mass (or flux) per channel, default ``"flux"``.

    Returns
    -------
    xarray.Dataset
        Variables with the cube's non-channel dimensions (usually ``y, x``),
        all float64:

        - ``surface_density``: ``V1`` per unit area, units
          ``"<variable units> kpc-2"`` (physical cube) or
          ``"<variable units> arcsec-2"`` (observed cube); zero where there
          is no mass.
        - ``velocity``: mean LOS velocity, ``"km s-1"``; NaN where
          ``V1 <= 0``.
        - ``dispersion``: ``"km s-1"``; NaN where ``V1 <= 0`` or
          ``V1**2 - V2 <= 0`` (all mass in one channel).

        NaN values in the cube propagate.  The cube's attributes are kept,
        with ``moments_reference_velocity_kms`` added.

    Raises
    ------
    ValidationError
        If ``variable`` is missing or has no ``channel`` dimension, if the
        channel axis is not a velocity, or if the spaxel size is unknown.
    UnitsError
        If ``channel_type`` is ``"velocity"`` but the channel units are not
        a velocity.

    Examples
    --------
    >>> import numpy as np, xarray as xr
    >>> m = np.zeros((3, 1, 2)); m[:, 0, 0] = [1.0, 2.0, 1.0]
    >>> cube = xr.Dataset(
    ...     {"flux": (("channel", "y", "x"), m, {"units": "Msun"})},
    ...     coords={"channel": ("channel", [-10.0, 0.0, 10.0], {"units": "km s-1"}),
    ...             "y": ("y", [0.0], {"units": "kpc"}),
    ...             "x": ("x", [-0.25, 0.25], {"units": "kpc"})},
    ...     attrs={"pixel_scale_kpc": 0.5, "channel_type": "velocity"})
    >>> mom = moments(cube)
    >>> mom["surface_density"].values.tolist(), mom["surface_density"].attrs["units"]
    ([[16.0, 0.0]], 'Msun kpc-2')
    >>> round(float(mom["dispersion"][0, 0]), 6), bool(np.isnan(mom["velocity"][0, 1]))
    (8.944272, True)
    """
    if not isinstance(cube, xr.Dataset):
        raise ValidationError(
            f"cube must be an xarray.Dataset, got {type(cube).__name__}; build one with rifs_xr.cube.open_cube"
        )
    if variable not in cube.data_vars:
        raise ValidationError(
            f"variable {variable!r} is not a data variable of the cube (it has {sorted(map(str, cube.data_vars))});"
            " pass variable=<name of the mass/flux variable>"
        )
    data = cube[variable]
    if "channel" not in data.dims:
        raise ValidationError(
            f"variable {variable!r} has dims {data.dims}, with no 'channel' dimension; moments reduce over"
            " the channel (velocity) axis"
        )
    vel = _velocity_kms(cube)
    area, area_unit = _pixel_area(cube)

    # Shift velocities by the middle of the channel range: the one-pass sums
    # then lose at most eps * (vbar - ref)**2 / sigma**2 in the variance.
    ref = 0.5 * (float(vel.min()) + float(vel.max()))
    dv = xr.DataArray(vel - ref, dims=("channel",))

    m = data.astype(np.float64)
    if "channel" in m.coords:
        m = m.drop_vars("channel")
    v1, s1, s2, v2 = _channel_sums(m, dv)

    v1_pos = v1.where(v1 > 0)  # NaN where no signal: divisions below then stay NaN, without warnings
    shift = s1 / v1_pos
    velocity = ref + shift
    dev2 = s2 - s1 * shift  # sum_k m_k (v_k - vbar)**2
    den = v1 * v1 - v2
    var = v1_pos * dev2 / den.where(den > 0)
    dispersion = np.sqrt(var.where(var >= 0))

    munits = data.attrs.get("units")
    sd_units = f"{munits} {area_unit}-2" if munits else f"{area_unit}-2"
    out = xr.Dataset(
        {
            "surface_density": (v1 / area).assign_attrs(
                units=sd_units, long_name="surface density (sum over channels per spaxel area)"
            ),
            "velocity": velocity.assign_attrs(units=_KMS, long_name="mean line-of-sight velocity"),
            "dispersion": dispersion.assign_attrs(units=_KMS, long_name="line-of-sight velocity dispersion"),
        },
        attrs=dict(cube.attrs),
    )
    out.attrs["moments_reference_velocity_kms"] = ref
    out.attrs["moments_variable"] = variable
    return out
