"""Tests for rifs_xr.io.open_cube: every source format, laziness, chunking, validation."""

from __future__ import annotations

import os

import astropy.units as u
import dask
import dask.array as da
import numpy as np
import pytest
import xarray as xr
from astropy.io import fits
from dask.callbacks import Callback

from rifs_xr.io import CHANNEL_UNITS, FitsLazyArray, channel_kind, open_cube
from rifs_xr.errors import InputFormatError, RifsError, UnitsError, ValidationError

NV, NY, NX = 7, 4, 6
VEL = np.linspace(-300.0, 300.0, NV)
NT = 5  # pixels per side of the (square) TNG fixtures


# --------------------------------------------------------------------------- helpers


class CountComputes(Callback):
    """Counts dask computations (one ``_start`` per compute call)."""

    def __init__(self):
        super().__init__()
        self.n = 0

    def _start(self, dsk):
        self.n += 1


def _forbidden_scheduler(dsk, keys, **kwargs):
    raise AssertionError("something was computed while opening the cube")


def cube_data(shape=(NV, NY, NX), dtype="f8", seed=0):
    return np.random.default_rng(seed).random(shape).astype(dtype) + 0.5


def open_array(data=None, **kw):
    kw = {"channel": VEL, "channel_units": "km s-1", "pixel_scale_kpc": 0.2, **kw}
    return open_cube(cube_data() if data is None else data, **kw)


TNG_HEADER = {
    "FOV_KPC": 1.0,  # 5 pixels of 0.2 kpc
    "NPIXEL": NT,
    "FOVSIZE": 6.0,
    "FOVUNIT": "rhalf",
    "VLIM": 350.0,
    "DELV": 100.0,
    "NVAXEL": NV,
    "SUBID": 1234,
    "SNAPNUM": 99,
    "AXIS": 2,
    "PARTTYPE": "stars",
}


def tng_data(dtype="f8"):
    return cube_data((NV, NT, NT), dtype=dtype)


def write_tng(path, cube, header=None):
    """Write ``cube`` (Nv, Ny, Nx) in the TNG layout: numpy shape (Ny, Nx, Nv)."""
    hdu = fits.PrimaryHDU(np.ascontiguousarray(cube.transpose(1, 2, 0)))
    hdu.header.update(TNG_HEADER if header is None else header)
    hdu.writeto(path)
    return path


def write_wcs_cube(path, cube, *, ctype="WAVE", cunit="Angstrom", crval=5000.0, cdelt=2.0, crpix=1.0, cdelt12=(0.2, 0.2), spatial_unit="kpc", extra=None):
    hdu = fits.PrimaryHDU(cube)
    h = hdu.header
    h.update(CTYPE3=ctype, CRVAL3=crval, CDELT3=cdelt, CRPIX3=crpix)
    if cunit is not None:
        h["CUNIT3"] = cunit
    h.update(CDELT1=cdelt12[0], CDELT2=cdelt12[1], CUNIT1=spatial_unit, CUNIT2=spatial_unit)
    h.update(extra or {})
    hdu.writeto(path)
    return path


@pytest.fixture
def record_fits_reads(monkeypatch):
    """Record the key of every FitsLazyArray read."""
    keys = []
    original = FitsLazyArray.__getitem__

    def getitem(self, key):
        keys.append(key)
        return original(self, key)

    monkeypatch.setattr(FitsLazyArray, "__getitem__", getitem)
    return keys


def _span(key, axis, n):
    start, stop, _ = key[axis].indices(n)
    return start, stop


# --------------------------------------------------------------------------- array sources


def test_numpy_source_layout_coords_and_attrs():
    data = cube_data()
    ds = open_array(data, chunks=3, attrs={"galaxy": "g1"})
    assert isinstance(ds, xr.Dataset)
    assert ds.flux.dims == ("channel", "y", "x")
    assert isinstance(ds.flux.data, da.Array)
    np.testing.assert_array_equal(ds.flux.values, data)
    assert ds.channel.attrs["units"] == "km s-1" and ds.x.attrs["units"] == ds.y.attrs["units"] == "kpc"
    np.testing.assert_allclose(ds.channel.values, VEL)
    assert ds.attrs["pixel_scale_kpc"] == 0.2
    assert ds.attrs["channel_type"] == "velocity" and ds.attrs["channel_units"] == "km s-1"
    assert ds.attrs["galaxy"] == "g1" and ds.attrs["nonfinite_policy"] == "raise"
    # pixel centres measured from the field centre, nx != ny
    np.testing.assert_allclose(ds.x.values, (np.arange(NX) + 0.5 - NX / 2) * 0.2)
    np.testing.assert_allclose(ds.y.values, (np.arange(NY) + 0.5 - NY / 2) * 0.2)
    assert abs(ds.x.values.sum()) < 1e-12 and abs(ds.y.values.sum()) < 1e-12


def test_odd_grid_centre_pixel_at_zero():
    ds = open_array(cube_data((NV, 5, 3)))
    np.testing.assert_allclose(ds.x.values, [-0.2, 0.0, 0.2], atol=1e-15)
    np.testing.assert_allclose(ds.y.values, [-0.4, -0.2, 0.0, 0.2, 0.4], atol=1e-15)


@pytest.mark.parametrize("chunks, expected", [(3, (3, 3, 1)), (2, (2, 2, 2, 1)), (5, (5, 2)), (100, (7,))])
def test_chunked_over_channel_only(chunks, expected):
    ds = open_array(chunks=chunks, variance=cube_data(seed=1))
    for name in ("flux", "variance"):
        assert ds[name].data.chunks == (expected, (NY,), (NX,))


def test_dask_input_is_rechunked_over_channel_only():
    lazy = da.from_array(cube_data(), chunks=(2, 2, 3))
    ds = open_array(lazy, chunks=4)
    assert ds.flux.data.chunks == ((4, 3), (NY,), (NX,))


def test_default_chunks_from_memory_budget():
    plane = NY * NX * 8
    ds = open_array(block_bytes=3 * plane + 1)
    assert ds.flux.data.chunks[0] == (3, 3, 1)
    ds32 = open_array(cube_data(dtype="f4"), block_bytes=3 * plane)  # float32: 6 planes fit; 2 blocks needed
    assert ds32.flux.data.chunks[0] == (4, 3) and ds32.flux.dtype == np.float32  # of equal length, not (6, 1)


def test_variance_and_ivar_variables():
    var = cube_data(seed=2)
    ds = open_array(variance=var, chunks=2)
    assert set(ds.data_vars) == {"flux", "variance"}
    np.testing.assert_array_equal(ds.variance.values, var)
    ds = open_array(ivar=da.from_array(1 / var), chunks=2)
    assert set(ds.data_vars) == {"flux", "ivar"}
    np.testing.assert_allclose(ds.ivar.values, 1 / var)


def test_integer_and_list_inputs_become_float():
    ds = open_array(np.ones((NV, NY, NX), dtype="i4"), variance=np.ones((NV, NY, NX)).tolist())
    assert ds.flux.dtype == np.float64 and ds.variance.dtype == np.float64


def test_velocity_in_m_per_s_converted_to_km_per_s():
    ds = open_array(channel=VEL * 1000.0, channel_units="m/s")
    np.testing.assert_allclose(ds.channel.values, VEL)
    assert ds.channel.attrs["units"] == "km s-1" and ds.attrs["channel_type"] == "velocity"


def test_wavelength_in_nm_converted_to_angstrom():
    ds = open_array(channel=500.0 + np.arange(NV), channel_units="nm")
    np.testing.assert_allclose(ds.channel.values, 5000.0 + 10.0 * np.arange(NV))
    assert ds.channel.attrs["units"] == "Angstrom" and ds.attrs["channel_type"] == "wavelength"


def test_quantity_channel():
    ds = open_array(channel=(VEL * u.km / u.s).to(u.m / u.s), channel_units=None)
    np.testing.assert_allclose(ds.channel.values, VEL)


def test_other_named_quantity_keeps_its_units():
    ds = open_array(channel=np.arange(1.0, NV + 1), channel_units="Gyr", channel_type="age")
    assert ds.attrs["channel_type"] == "age" and ds.channel.attrs["units"] == "Gyr"
    np.testing.assert_allclose(ds.channel.values, np.arange(1.0, NV + 1))
    # dimensionless quantities get the CF unit "1", which parses back
    ds = open_array(channel=np.linspace(-1, 0.5, NV), channel_units=u.dimensionless_unscaled, channel_type="logZ")
    assert ds.channel.attrs["units"] == "1" and ds.attrs["channel_type"] == "logZ"
    assert channel_kind("km/s") == "velocity" and channel_kind("um") == "wavelength" and channel_kind("Gyr") is None
    assert CHANNEL_UNITS == {"velocity": "km s-1", "wavelength": "Angstrom"}


def test_single_channel_cube():
    ds = open_array(cube_data((1, NY, NX)), channel=[0.0])
    assert ds.sizes == {"channel": 1, "y": NY, "x": NX}


# --------------------------------------------------------------------------- non-finite policy


def test_nonfinite_mask_gives_mask_and_zeros():
    data = cube_data()
    data[2, 1, 3] = np.nan
    data[5, 0, 0] = np.inf
    var = cube_data(seed=3)
    var[4, 2, 2] = np.nan
    ds = open_array(data, variance=var, nonfinite="mask", chunks=3)
    assert ds.attrs["nonfinite_policy"] == "mask"
    assert ds.mask.dtype == bool and ds.mask.dims == ("channel", "y", "x")
    assert ds.mask.data.chunks == ds.flux.data.chunks
    mask = ds.mask.values
    expected = np.zeros(data.shape, bool)
    expected[2, 1, 3] = expected[5, 0, 0] = expected[4, 2, 2] = True
    np.testing.assert_array_equal(mask, expected)
    flux = ds.flux.values
    assert np.all(np.isfinite(flux)) and flux[2, 1, 3] == 0 and flux[5, 0, 0] == 0 and flux[4, 2, 2] == 0
    np.testing.assert_array_equal(flux[~expected], data[~expected])
    assert ds.variance.values[4, 2, 2] == 0 and np.all(np.isfinite(ds.variance.values))


def test_nonfinite_mask_on_dask_input_is_lazy():
    data = cube_data()
    data[6, 3, 5] = np.nan
    with CountComputes() as counter:
        ds = open_array(da.from_array(data, chunks=(2, NY, NX)), nonfinite="mask")
    assert counter.n == 0
    assert int(ds.mask.sum()) == 1 and float(ds.flux[6, 3, 5]) == 0.0


def test_nan_in_dask_flux_raises_only_at_compute():
    data = cube_data()
    data[4, 1, 1] = np.nan
    ds = open_array(da.from_array(data), chunks=2)  # no error yet
    ds.flux[:4].compute()  # the clean channels compute fine
    with pytest.raises(ValidationError, match=r"flux contains NaN or inf \(first value nan, in channel 4\).*nonfinite='mask'"):
        ds.flux.compute()


def test_negative_variance_in_dask_raises_at_compute():
    var = cube_data()
    var[1, 0, 0] = -1.0
    ds = open_array(variance=da.from_array(var))
    with pytest.raises(ValidationError, match="variance has negative values"):
        ds.variance.compute()


# --------------------------------------------------------------------------- laziness


def test_opening_computes_nothing(tmp_path):
    nc = tmp_path / "c.nc"
    zarr_path = tmp_path / "c.zarr"
    open_array(variance=cube_data(seed=1)).to_netcdf(nc, engine="h5netcdf")
    open_array(variance=cube_data(seed=1)).to_zarr(zarr_path, consolidated=False)
    tng = write_tng(tmp_path / "tng.fits", tng_data())
    wcs = write_wcs_cube(tmp_path / "wave.fits", cube_data())
    lazy = da.from_array(cube_data(), chunks=(3, 2, 2))
    sources = [
        lambda: open_array(lazy, variance=da.from_array(cube_data(seed=4)), chunks=2),
        lambda: open_array(lazy, nonfinite="mask"),
        lambda: open_cube(open_array(lazy)),
        lambda: open_cube(nc, chunks=3),
        lambda: open_cube(zarr_path, chunks=3),
        lambda: open_cube(tng, chunks=3),
        lambda: open_cube(wcs, chunks=3),
    ]
    for make in sources:
        with CountComputes() as counter, dask.config.set(scheduler=_forbidden_scheduler):
            ds = make()
        assert counter.n == 0
        assert isinstance(ds.flux.data, da.Array)
    with CountComputes() as counter:  # the counter does see computations
        ds.flux.sum().compute()
    assert counter.n == 1


def test_fits_open_reads_no_data(tmp_path, record_fits_reads):
    open_cube(write_tng(tmp_path / "tng.fits", tng_data()), chunks=2)
    open_cube(write_wcs_cube(tmp_path / "wave.fits", cube_data()), chunks=2)
    assert record_fits_reads == []


def test_generic_fits_reads_only_requested_channels(tmp_path, record_fits_reads):
    data = cube_data()
    ds = open_cube(write_wcs_cube(tmp_path / "wave.fits", data), chunks=2)
    assert ds.flux.data.chunks == ((2, 2, 2, 1), (NY,), (NX,))
    np.testing.assert_array_equal(ds.flux[2:4].values, data[2:4])
    assert record_fits_reads, "nothing was read"
    for key in record_fits_reads:
        start, stop = _span(key, 0, NV)
        assert 2 <= start and stop <= 4, key


def test_tng_fits_reads_only_requested_channels(tmp_path, record_fits_reads):
    data = tng_data()
    ds = open_cube(write_tng(tmp_path / "tng.fits", data), chunks=3)
    np.testing.assert_array_equal(ds.flux[3:6].values, data[3:6])
    assert record_fits_reads
    for key in record_fits_reads:  # the file's last numpy axis is the channel
        start, stop = _span(key, 2, NV)
        assert 3 <= start and stop <= 6, key


def test_zarr_reads_only_requested_channels(tmp_path):
    """Corrupt the chunk of channel 6 on disk: channels 0-5 still compute."""
    path = tmp_path / "c.zarr"
    data = cube_data()
    open_array(data, chunks=3).to_zarr(path, consolidated=False)
    chunk_files = sorted(os.listdir(path / "flux" / "c"))
    assert chunk_files == ["0", "1", "2"]
    last = path / "flux" / "c" / "2" / "0" / "0"
    last.write_bytes(b"this is not a zarr chunk")
    ds = open_cube(path, chunks=3)
    np.testing.assert_array_equal(ds.flux[:6].values, data[:6])
    with pytest.raises(Exception):
        ds.flux[6].values


# --------------------------------------------------------------------------- xarray sources


def test_xarray_dataset_is_validated_and_normalised():
    data = cube_data()
    src = xr.Dataset(
        {"density": (("vel", "row", "col"), data, {"units": "Msun"}), "ivar": (("vel", "row", "col"), 1 / data)},
        coords={
            "vel": ("vel", VEL * 1e3, {"units": "m s-1"}),
            "row": ("row", 300.0 * np.arange(NY), {"units": "pc"}),
            "col": ("col", -300.0 * np.arange(NX), {"units": "pc"}),  # descending x is fine: spacing is |dx|
        },
        attrs={"origin": "test"},
    )
    ds = open_cube(src, chunks=4)
    assert ds.flux.dims == ("channel", "y", "x") and set(ds.data_vars) == {"flux", "ivar"}
    np.testing.assert_allclose(ds.channel.values, VEL)
    assert ds.attrs["pixel_scale_kpc"] == pytest.approx(0.3) and ds.attrs["origin"] == "test"
    assert ds.flux.attrs["units"] == "Msun"
    np.testing.assert_allclose(ds.x.values, (np.arange(NX) + 0.5 - NX / 2) * 0.3)
    assert ds.flux.data.chunks == ((4, 3), (NY,), (NX,))
    np.testing.assert_array_equal(ds.flux.values, data)


def test_xarray_transposed_variance_follows_flux_dims():
    data = cube_data()
    src = xr.Dataset(
        {
            "flux": (("channel", "y", "x"), data),
            "variance": (("x", "y", "channel"), data.transpose(2, 1, 0) * 2),
        },
        coords={"channel": ("channel", VEL, {"units": "km/s"})},
        attrs={"pixel_scale_kpc": 0.5},
    )
    ds = open_cube(src)
    np.testing.assert_allclose(ds.variance.values, data * 2)


def test_xarray_dataarray_with_keywords_overriding():
    arr = xr.DataArray(cube_data(), dims=("channel", "y", "x"), attrs={"pixel_scale_kpc": 0.4, "channel_units": "km/s"})
    ds = open_cube(arr, channel=VEL)
    assert ds.attrs["pixel_scale_kpc"] == 0.4
    ds = open_cube(arr, channel=VEL, pixel_scale_kpc=0.1)
    assert ds.attrs["pixel_scale_kpc"] == 0.1


def test_xarray_reopen_is_identical():
    ds = open_array(variance=cube_data(seed=5), chunks=3, attrs={"galaxy": "g"})
    again = open_cube(ds, chunks=3)
    xr.testing.assert_identical(again, ds)


# --------------------------------------------------------------------------- files


def test_tng_fits_layout(tmp_path):
    data = tng_data(dtype="f4")
    path = write_tng(tmp_path / "subhalo_1234.fits", data)
    assert fits.getdata(path).shape == (NT, NT, NV)  # the fixture is in the TNG layout
    ds = open_cube(path, chunks=3)
    assert ds.flux.dims == ("channel", "y", "x") and ds.flux.shape == (NV, NT, NT)
    assert ds.flux.data.chunks == ((3, 3, 1), (NT,), (NT,))
    np.testing.assert_allclose(ds.x.values, (np.arange(NT) + 0.5 - NT / 2) * 0.2)
    np.testing.assert_array_equal(ds.flux.values, data)  # transpose (2, 0, 1) of the file's array
    vlim, delv = TNG_HEADER["VLIM"], TNG_HEADER["DELV"]
    np.testing.assert_allclose(ds.channel.values, -vlim + delv / 2 + delv * np.arange(NV))
    assert ds.channel.values[0] == -300.0 and ds.channel.values[-1] == 300.0
    assert ds.channel.attrs["units"] == "km s-1" and ds.attrs["channel_type"] == "velocity"
    assert ds.attrs["pixel_scale_kpc"] == pytest.approx(TNG_HEADER["FOV_KPC"] / TNG_HEADER["NPIXEL"])
    assert ds.attrs["r_half_kpc"] == pytest.approx(TNG_HEADER["FOV_KPC"] / TNG_HEADER["FOVSIZE"])
    assert ds.attrs["tng_subid"] == 1234 and ds.attrs["tng_snapnum"] == 99 and ds.attrs["tng_axis"] == 2
    assert ds.attrs["tng_parttype"] == "stars" and ds.attrs["tng_fovunit"] == "rhalf"
    assert ds.attrs["format"] == "tng-losvd" and ds.attrs["source"] == "subhalo_1234.fits"


def test_tng_fits_gzip(tmp_path):
    data = tng_data()
    ds = open_cube(write_tng(tmp_path / "tng.fits.gz", data), chunks=2)
    np.testing.assert_array_equal(ds.flux.values, data)


def test_generic_fits_linear_wavelength(tmp_path):
    data = cube_data(dtype="f4")
    path = write_wcs_cube(tmp_path / "wave.fits", data, cunit="nm", crval=500.0, cdelt=0.2, crpix=3.0, extra={"BUNIT": "erg/s"})
    ds = open_cube(path, chunks=3)
    np.testing.assert_allclose(ds.channel.values, 10 * (500.0 + 0.2 * (np.arange(1, NV + 1) - 3.0)))
    assert ds.channel.attrs["units"] == "Angstrom" and ds.attrs["channel_type"] == "wavelength"
    assert ds.attrs["pixel_scale_kpc"] == pytest.approx(0.2) and ds.flux.attrs["units"] == "erg/s"
    np.testing.assert_array_equal(ds.flux.values, data)
    assert ds.flux.dtype == np.float32


def test_generic_fits_log_wavelength(tmp_path):
    crval, cdelt, crpix = 3600.0, 0.9, 2.0
    path = write_wcs_cube(tmp_path / "log.fits", cube_data(), ctype="WAVE-LOG", cunit="Angstrom", crval=crval, cdelt=cdelt, crpix=crpix)
    ds = open_cube(path)
    p = np.arange(1, NV + 1)  # FITS pixels are 1-based
    expected = crval * np.exp(cdelt * (p - crpix) / crval)  # FITS WCS paper III, WAVE-LOG
    np.testing.assert_allclose(ds.channel.values, expected, rtol=1e-12)
    ratios = ds.channel.values[1:] / ds.channel.values[:-1]
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-12)  # log-spaced
    assert ds.channel.attrs["units"] == "Angstrom"


def test_generic_fits_velocity_axis_in_extension(tmp_path):
    data = cube_data()
    image = fits.ImageHDU(data, name="FLUX")
    image.header.update(CTYPE3="VRAD", CUNIT3="m/s", CRVAL3=-3e5, CDELT3=1e5, CRPIX3=1.0)
    path = tmp_path / "ext.fits"
    fits.HDUList([fits.PrimaryHDU(), image]).writeto(path)
    ds = open_cube(path, pixel_scale_kpc=0.25)
    np.testing.assert_allclose(ds.channel.values, -300.0 + 100.0 * np.arange(NV))
    assert ds.attrs["channel_type"] == "velocity" and ds.attrs["pixel_scale_kpc"] == 0.25
    np.testing.assert_array_equal(ds.flux.values, data)
    assert open_cube(path, hdu=1, pixel_scale_kpc=0.25).flux.shape == data.shape


def test_fits_integer_data_scaled_lazily(tmp_path):
    raw = np.arange(NV * NY * NX, dtype="i2").reshape(NV, NY, NX)
    path = write_wcs_cube(tmp_path / "int.fits", raw, extra={"BSCALE": 0.5, "BZERO": 10.0})
    ds = open_cube(path)
    np.testing.assert_allclose(ds.flux.values, fits.getdata(path))
    np.testing.assert_allclose(ds.flux.values, raw * 0.5 + 10.0)


def test_netcdf_round_trip_identical(tmp_path):
    ds = open_array(variance=cube_data(seed=6), chunks=3, attrs={"galaxy": "g"})
    path = tmp_path / "cube.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    again = open_cube(path, chunks=3)
    assert again.flux.data.chunks == ds.flux.data.chunks
    xr.testing.assert_identical(again.compute(), ds.compute())
    assert again.encoding["source"] == str(path)


@pytest.mark.filterwarnings("ignore:Consolidated metadata")
def test_zarr_round_trip_identical(tmp_path):
    data = cube_data()
    data[1, 2, 3] = np.nan
    ds = open_array(data, ivar=cube_data(seed=7), chunks=2, nonfinite="mask")
    path = tmp_path / "cube.zarr"
    ds.to_zarr(path)
    again = open_cube(path, chunks=2)
    xr.testing.assert_identical(again.compute(), ds.compute())
    assert again.attrs["nonfinite_policy"] == "mask"


def test_hdf5_extension_and_variable_choice(tmp_path):
    data = cube_data()
    src = xr.Dataset(
        {"mass": (("channel", "y", "x"), data), "other": (("channel", "y", "x"), data * 2)},
        coords={"channel": ("channel", VEL, {"units": "km s-1"})},
        attrs={"pixel_scale_kpc": 0.2},
    )
    path = tmp_path / "cube.h5"
    src.to_netcdf(path, engine="h5netcdf")
    with pytest.raises(ValidationError, match="pass variable="):
        open_cube(path)
    np.testing.assert_array_equal(open_cube(path, variable="other").flux.values, data * 2)


# --------------------------------------------------------------------------- validation errors


def _xr(x=None, y=None, units="kpc"):
    x = np.arange(NX) * 0.2 if x is None else x
    y = np.arange(NY) * 0.2 if y is None else y
    return xr.Dataset(
        {"flux": (("channel", "y", "x"), cube_data())},
        coords={"channel": ("channel", VEL, {"units": "km/s"}), "x": ("x", x, {"units": units}), "y": ("y", y, {"units": units})},
    )


def _nan_flux():
    data = cube_data()
    data[3, 0, 1] = np.nan
    return data


def _neg_var():
    var = cube_data()
    var[0, 0, 0] = -0.5
    return var


BAD_INPUTS = {
    "2-D data": (lambda: open_array(np.ones((NY, NX))), ValidationError, r"must be 3-D.*got 2-D"),
    "4-D data": (lambda: open_array(np.ones((2, NV, NY, NX))), ValidationError, r"must be 3-D.*got 4-D"),
    "non-uniform x spacing": (
        lambda: open_cube(_xr(x=np.array([0, 0.2, 0.4, 0.7, 0.9, 1.1]))),
        ValidationError,
        r"pixels must be uniform.*x coordinate",
    ),
    "non-square pixels": (lambda: open_cube(_xr(y=np.arange(NY) * 0.3)), ValidationError, r"pixels must be square"),
    "descending channels": (
        lambda: open_array(channel=VEL[::-1]),
        ValidationError,
        r"strictly increasing.*descending.*reverse",
    ),
    "unsorted channels": (
        lambda: open_array(channel=VEL[[0, 1, 3, 2, 4, 5, 6]]),
        ValidationError,
        r"strictly increasing; channel 3",
    ),
    "duplicated channels": (
        lambda: open_array(channel=np.r_[VEL[:3], VEL[2:6]]),
        ValidationError,
        r"channel coordinates are duplicated",
    ),
    "wrong number of channels": (lambda: open_array(channel=VEL[:-1]), ValidationError, r"one centre per channel \(7\)"),
    "missing channel": (lambda: open_array(channel=None), ValidationError, r"channel is missing"),
    "missing units": (lambda: open_array(channel_units=None), UnitsError, r"channel_units is missing"),
    "unknown units": (lambda: open_array(channel_units="furlongs per fortnite"), UnitsError, r"not a unit astropy understands"),
    "neither velocity nor wavelength": (
        lambda: open_array(channel_units="Gyr"),
        UnitsError,
        r"neither a velocity nor a wavelength.*channel_type=",
    ),
    "channel_type contradicts units": (
        lambda: open_array(channel_units="km/s", channel_type="wavelength"),
        UnitsError,
        r"contradicts channel_units",
    ),
    "pixel scale zero": (lambda: open_array(pixel_scale_kpc=0.0), ValidationError, r"pixel_scale_kpc must be > 0"),
    "pixel scale negative": (lambda: open_array(pixel_scale_kpc=-0.2), ValidationError, r"pixel_scale_kpc must be > 0"),
    "pixel scale missing": (lambda: open_array(pixel_scale_kpc=None), ValidationError, r"pixel_scale_kpc is missing"),
    "pixel scale NaN": (lambda: open_array(pixel_scale_kpc=float("nan")), ValidationError, r"pixel_scale_kpc must be finite"),
    "NaN in numpy flux": (lambda: open_array(_nan_flux()), ValidationError, r"flux contains 1 NaN or inf.*channel 3.*nonfinite='mask'"),
    "negative variance": (lambda: open_array(variance=_neg_var()), ValidationError, r"variance has negative values"),
    "variance of the wrong shape": (
        lambda: open_array(variance=np.ones((NV, NY, NX + 1))),
        ValidationError,
        r"variance must have the shape of flux",
    ),
    "both variance and ivar": (
        lambda: open_array(variance=np.ones((NV, NY, NX)), ivar=np.ones((NV, NY, NX))),
        ValidationError,
        r"either variance= or ivar=, not both",
    ),
    "unknown nonfinite policy": (lambda: open_array(nonfinite="ignore"), ValidationError, r"nonfinite must be one of"),
    "block_bytes below one plane": (
        lambda: open_array(block_bytes=NY * NX * 8 - 1),
        ValidationError,
        r"block_bytes=.*smaller than one channel plane",
    ),
    "block_bytes below one plane with chunks": (
        lambda: open_array(block_bytes=100, chunks=2),
        ValidationError,
        r"smaller than one channel plane",
    ),
    "zero chunks": (lambda: open_array(chunks=0), ValidationError, r"chunks must be an integer >= 1"),
    "string data": (lambda: open_array(np.full((NV, NY, NX), "a")), ValidationError, r"real numbers"),
    "unsupported source": (lambda: open_cube({"flux": 1}), ValidationError, r"cannot open a cube from a dict"),
    "path does not exist": (lambda: open_cube("/nonexistent/cube.fits"), InputFormatError, r"does not exist"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_raises(case):
    make, error, pattern = BAD_INPUTS[case]
    with pytest.raises(error, match=pattern) as info:
        make()
    assert isinstance(info.value, RifsError)


def test_truncated_fits(tmp_path):
    good = write_wcs_cube(tmp_path / "good.fits", cube_data())
    raw = good.read_bytes()
    truncated = tmp_path / "truncated.fits"
    truncated.write_bytes(raw[: len(raw) - 2880])
    with pytest.raises(InputFormatError, match="truncated"):
        open_cube(truncated)
    tng = write_tng(tmp_path / "tng.fits", tng_data()).read_bytes()
    (tmp_path / "tng_cut.fits").write_bytes(tng[:3000])
    with pytest.raises(InputFormatError, match="truncated"):
        open_cube(tmp_path / "tng_cut.fits")


def test_corrupt_fits(tmp_path):
    path = tmp_path / "corrupt.fits"
    path.write_bytes(b"definitely not FITS " * 300)
    with pytest.raises(InputFormatError, match=r"cannot read FITS file .*complete FITS file"):
        open_cube(path)
    header_only = tmp_path / "half_header.fits"
    header_only.write_bytes(write_wcs_cube(tmp_path / "g.fits", cube_data()).read_bytes()[:1000])
    with pytest.raises(InputFormatError):
        open_cube(header_only)


def test_tng_fits_wrong_axis_order(tmp_path):
    path = tmp_path / "tng_wrong.fits"
    hdu = fits.PrimaryHDU(tng_data())  # (Nv, Ny, Nx) instead of (Ny, Nx, Nv)
    hdu.header.update(TNG_HEADER)
    hdu.writeto(path)
    with pytest.raises(InputFormatError, match=r"\(Ny, Nx, Nv\).*wrong order"):
        open_cube(path)


def test_fits_errors(tmp_path):
    with pytest.raises(InputFormatError, match="no 3-D image HDU"):
        fits.PrimaryHDU(np.ones((3, 3))).writeto(tmp_path / "flat.fits")
        open_cube(tmp_path / "flat.fits")
    nonsquare = write_wcs_cube(tmp_path / "ns.fits", cube_data(), cdelt12=(0.2, 0.3))
    with pytest.raises(ValidationError, match="pixels must be square.*CDELT1"):
        open_cube(nonsquare)
    on_sky = write_wcs_cube(tmp_path / "sky.fits", cube_data(), cdelt12=(1e-4, 1e-4), spatial_unit="deg")
    with pytest.raises(ValidationError, match="no physical pixel scale.*pixel_scale_kpc="):
        open_cube(on_sky)
    assert open_cube(on_sky, pixel_scale_kpc=0.5).attrs["pixel_scale_kpc"] == 0.5
    with pytest.raises(ValidationError, match="cannot be given for a FITS file"):
        open_cube(on_sky, channel=VEL, pixel_scale_kpc=0.5)
    no_units = write_wcs_cube(tmp_path / "age.fits", cube_data(), ctype="AGE", cunit=None)
    with pytest.raises(UnitsError, match="no CUNIT3"):
        open_cube(no_units)
    age = write_wcs_cube(tmp_path / "age2.fits", cube_data(), ctype="AGE", cunit="Gyr", crval=1.0, cdelt=1.0)
    with pytest.raises(UnitsError, match="neither a velocity nor a wavelength"):
        open_cube(age)
    assert open_cube(age, channel_type="age").attrs["channel_type"] == "age"
    descending = write_wcs_cube(tmp_path / "desc.fits", cube_data(), cdelt=-2.0)
    with pytest.raises(ValidationError, match="descending"):
        open_cube(descending)
    with pytest.raises(InputFormatError, match="no HDU 5"):
        open_cube(nonsquare, hdu=5)


def test_unknown_extension_and_bad_stores(tmp_path):
    path = tmp_path / "cube.dat"
    path.write_bytes(b"123")
    with pytest.raises(InputFormatError, match=r"cannot tell the format.*\.fits.*\.nc.*\.zarr"):
        open_cube(path)
    bad_nc = tmp_path / "bad.nc"
    bad_nc.write_bytes(b"not netcdf")
    with pytest.raises(InputFormatError, match="cannot open .* as netCDF"):
        open_cube(bad_nc)
    empty_dir = tmp_path / "empty.zarr"
    empty_dir.mkdir()
    with pytest.raises(InputFormatError, match="as a Zarr store"):
        open_cube(empty_dir)


def test_xarray_metadata_errors():
    with pytest.raises(UnitsError, match="not a length"):
        open_cube(_xr(units="Gyr"))
    no_units = _xr()
    no_units.x.attrs.clear()
    no_units.y.attrs.clear()
    with pytest.raises(UnitsError, match="no units attribute"):
        open_cube(no_units)
    assert open_cube(no_units, pixel_scale_kpc=0.2).attrs["pixel_scale_kpc"] == 0.2
    with pytest.raises(ValidationError, match="3-D"):
        open_cube(xr.DataArray(np.ones((3, 3)), dims=("y", "x")))
    with pytest.raises(ValidationError, match="variable 'nope' not found"):
        open_cube(_xr(), variable="nope")


def test_errors_are_one_family():
    for error in (ValidationError, UnitsError, InputFormatError):
        assert issubclass(error, RifsError) and issubclass(error, ValueError)
