"""Out-of-core behaviour: channel blocks from a memory budget, streaming, laziness, chunk invariance."""

from __future__ import annotations

import threading

import cloudpickle
import dask
import dask.array as da
import numpy as np
import pytest
import xarray as xr
import zarr
from dask.callbacks import Callback

from rifs_xr import LSF, Noise, Seeing, observe, open_cube, open_observation, write_observation
from rifs_xr._plumbing import DEFAULT_BLOCK_BYTES, channel_block_size, default_block_bytes
from rifs_xr.errors import ValidationError

N_PIX = 48
PIXEL_SCALE_KPC = 0.25


def disc_planes(channel: np.ndarray, *, wavelength: bool = False) -> np.ndarray:
    """Rotating disc: a Gaussian line in velocity, or an absorption line in wavelength (float32)."""
    y, x = np.mgrid[:N_PIX, :N_PIX] + 0.5 - N_PIX / 2
    mass = np.exp(-(x**2 + (y / 0.6) ** 2) / (2 * 8.0**2))
    vlos = 150.0 * np.tanh(x / 4.0)
    if wavelength:
        centre = 6563.0 * (1 + vlos / 299792.458)
        spec = 1.0 - 0.5 * np.exp(-0.5 * ((channel[:, None, None] - centre[None]) / 3.0) ** 2)
    else:
        spec = np.exp(-0.5 * ((channel[:, None, None] - vlos[None]) / 50.0) ** 2)
    return (mass[None] * spec).astype(np.float32)


class CountingSource:
    """Makes a lazy cube block by block and counts how often each block is made (read)."""

    def __init__(self, channel: np.ndarray, chunk: int, *, wavelength: bool = False):
        self.channel, self.wavelength = channel, wavelength
        self.reads: dict[int, int] = {}
        self.lock = threading.Lock()
        n = channel.size
        chunks = (tuple(min(chunk, n - s) for s in range(0, n, chunk)), (N_PIX,), (N_PIX,))
        self.array = da.map_blocks(self._block, chunks=chunks, dtype=np.float32, meta=np.empty((0, 0, 0), np.float32))

    def __getstate__(self):  # picklable (to measure graphs) without the lock and the array
        return {"channel": self.channel, "wavelength": self.wavelength, "reads": {}}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.lock = threading.Lock()

    def _block(self, block_info=None):
        start, stop = block_info[None]["array-location"][0]
        with self.lock:
            self.reads[start] = self.reads.get(start, 0) + 1
        return disc_planes(self.channel[start:stop], wavelength=self.wavelength)


class HeldMemory(Callback):
    """Largest task result and largest total of results held at once by the local scheduler."""

    def __init__(self):
        super().__init__()
        self.largest = 0
        self.peak_held = 0

    @staticmethod
    def _nbytes(value) -> int:
        if isinstance(value, (tuple, list)):
            return sum(HeldMemory._nbytes(v) for v in value)
        return int(getattr(value, "nbytes", 0) or 0)

    def _posttask(self, key, result, dsk, state, worker_id):
        self.largest = max(self.largest, self._nbytes(result))
        held = sum(self._nbytes(v) for v in list(state["cache"].values()))
        self.peak_held = max(self.peak_held, held)


def velocity_cube(n_channel: int, **kw) -> xr.Dataset:
    """A velocity cube with one NaN pixel-channel, opened with ``nonfinite="mask"`` (so masks flow too)."""
    channel = np.linspace(-400.0, 400.0, n_channel)
    data = disc_planes(channel)
    data[n_channel // 2, N_PIX // 2, N_PIX // 2] = np.nan
    return open_cube(data, channel=channel, channel_units="km/s", pixel_scale_kpc=PIXEL_SCALE_KPC, nonfinite="mask", **kw)


def chain(cube: xr.Dataset, **kw):
    options = {"design": "N19", "redshift": 0.03, "seeing": 1.5, "lsf": LSF(sigma_kms=60.0),
               "noise": Noise(snr=15.0, reference_flux=5.0), "seed": 11, **kw}
    return observe(cube, **options)


# --------------------------------------------------------------------------- memory budget


def test_default_budget_and_session_setting():
    assert DEFAULT_BLOCK_BYTES == 64 * 2**20 and default_block_bytes() == DEFAULT_BLOCK_BYTES
    assert channel_block_size(3000, 512, 512, 4) == 64  # 3000 x 512 x 512 float32 -> 47 blocks of 64 MiB
    with dask.config.set({"rifs_xr.block_bytes": "16 MiB"}):
        assert channel_block_size(3000, 512, 512, 4) == 16
        cube = open_cube(da.zeros((40, 64, 64), chunks=(40, 64, 64), dtype="f4"), channel=np.arange(40.0),
                         channel_units="km/s", pixel_scale_kpc=0.2)
        assert cube.flux.data.chunks[0][0] == 40  # 40 planes of 16 KiB fit easily
    with dask.config.set({"rifs_xr.block_bytes": "twelve"}), pytest.raises(ValidationError, match="not a size"):
        default_block_bytes()


def test_tiny_budget_sets_the_block_of_every_stage_and_of_the_zarr_chunks(tmp_path):
    plane = N_PIX * N_PIX * 4  # float32 input
    cube = velocity_cube(60, block_bytes=6 * plane + 100)  # room for 6 planes, not 7
    assert cube.flux.data.chunks[0] == (6,) * 10
    obs = chain(cube)
    assert max(obs.rss.flux.chunks[1]) == 6 and max(obs.rss.ivar.chunks[1]) == 6
    assert obs.cube.flux.chunks[0] == (6,) * 10
    path = write_observation(obs, tmp_path / "tiny.zarr", progress=False)
    group = zarr.open_group(path, mode="r")
    ny, nx = obs.cube.sizes["y"], obs.cube.sizes["x"]
    assert group["cube/flux"].chunks == (6, ny, nx) and group["cube/mask"].chunks == (6, ny, nx)
    assert group["rss/flux"].chunks == (obs.rss.sizes["fibre"], 6)
    assert group.attrs["rifs_channel_block"] == 6


def test_the_chain_streams_channel_blocks_and_reads_each_block_once(tmp_path):
    n_channel, block = 400, 10
    source = CountingSource(np.linspace(-400.0, 400.0, n_channel), block)
    cube = open_cube(source.array, channel=source.channel, channel_units="km/s", pixel_scale_kpc=PIXEL_SCALE_KPC,
                     block_bytes=block * N_PIX * N_PIX * 4)
    obs = chain(cube)
    assert source.reads == {}  # building the chain computes nothing
    monitor = HeldMemory()
    with monitor, dask.config.set(scheduler="threads", num_workers=2):
        write_observation(obs, tmp_path / "stream.zarr", progress=False)
    assert source.reads == {start: 1 for start in range(0, n_channel, block)}  # rss and cube share one pass
    block_f64 = block * N_PIX * N_PIX * 8
    rss_f64 = obs.rss.sizes["fibre"] * n_channel * 8
    whole_cube = n_channel * N_PIX * N_PIX * 4
    assert whole_cube > 12 * block_f64  # so that the bounds below can fail
    assert monitor.largest <= max(2 * block_f64, 2 * rss_f64)
    assert monitor.peak_held <= 8 * block_f64 + 4 * rss_f64 < whole_cube


# --------------------------------------------------------------------------- chunk invariance


@pytest.mark.parametrize("method", ["shepard", "drizzle"])
def test_chunked_equals_unchunked_through_the_store(tmp_path, method):
    outputs = []
    for chunks in (None, 7, 1):
        cube = velocity_cube(31, chunks=chunks or 31)
        path = write_observation(chain(cube, reconstruction=method), tmp_path / f"{method}_{chunks}.zarr", progress=False)
        outputs.append(open_observation(path))
    reference = outputs[0]
    assert reference.cube.flux.chunks[0] == (31,) and outputs[1].cube.flux.chunks[0] == (7, 7, 7, 7, 3)
    for other in outputs[1:]:
        for part in ("rss", "cube"):
            for name in ("flux", "ivar", "mask"):
                want, got = getattr(reference, part)[name].values, getattr(other, part)[name].values
                np.testing.assert_array_equal(got, want, err_msg=f"{part}/{name}")


def test_wavelength_dependent_seeing_streams_with_operators_built_in_the_tasks(tmp_path):
    wave = np.geomspace(3600.0, 10300.0, 60)
    seeing = Seeing(fwhm_arcsec=1.5, wavelength_dependent=True)
    results = []
    for chunks in (60, 7):
        source = CountingSource(wave, chunks, wavelength=True)
        cube = open_cube(source.array, channel=wave, channel_units="Angstrom", frame="observed", pixel_scale_kpc=PIXEL_SCALE_KPC,
                         chunks=chunks)
        obs = chain(cube, seeing=seeing, lsf=LSF(resolving_power=2000.0))
        assert source.reads == {}
        # the per-block operators are not constants of the graph: it stays far smaller than one operator
        from rifs_xr.fibres import cube_pixel_scale_arcsec, fibre_operator
        from rifs_xr.placement import Placement

        scale = cube_pixel_scale_arcsec(cube, Placement(redshift=0.03))
        op = fibre_operator(obs.rss.attrs and __import__("rifs_xr").IFUDesign.preset("N19"), shape=(N_PIX, N_PIX),
                            pixel_scale_arcsec=scale, kernel=seeing.kernel(scale, wavelength_angstrom=5400.0)).matrix
        operator_bytes = op.data.nbytes + op.indices.nbytes + op.indptr.nbytes
        graph = dict(obs.rss.flux.data.__dask_graph__())
        n_blocks = obs.rss.attrs["fibre_operator_blocks"]
        assert n_blocks >= 5
        assert len(cloudpickle.dumps(graph)) < operator_bytes, "an operator travels in the graph"
        path = write_observation(obs, tmp_path / f"wave_{chunks}.zarr", progress=False)
        results.append(open_observation(path).cube.compute())
    np.testing.assert_array_equal(results[0].flux.values, results[1].flux.values)
    np.testing.assert_array_equal(results[0].ivar.values, results[1].ivar.values)


# --------------------------------------------------------------------------- lazy inputs from files


def _write_inputs(tmp_path, data, channel):
    from astropy.io import fits

    fits_path = tmp_path / "cube.fits"
    header = fits.Header()
    header.update({"CTYPE3": "VRAD", "CUNIT3": "km/s", "CRVAL3": float(channel[0]),
                   "CDELT3": float(channel[1] - channel[0]), "CRPIX3": 1.0})
    fits.PrimaryHDU(data, header=header).writeto(fits_path)
    ds = xr.Dataset({"flux": (("channel", "y", "x"), data)},
                    coords={"channel": ("channel", channel, {"units": "km s-1"})},
                    attrs={"pixel_scale_kpc": PIXEL_SCALE_KPC})
    zarr_path = tmp_path / "cube.zarr"
    ds.to_zarr(zarr_path, consolidated=False, zarr_format=3, encoding={"flux": {"chunks": (5, N_PIX, N_PIX)}})
    h5_path = tmp_path / "cube.h5"
    ds.to_netcdf(h5_path, engine="h5netcdf")
    return {"fits": fits_path, "zarr": zarr_path, "hdf5": h5_path}


def test_fits_zarr_and_hdf5_inputs_are_read_lazily_by_block(tmp_path):
    channel = np.linspace(-400.0, 400.0, 41)
    data = disc_planes(channel)
    budget = 5 * N_PIX * N_PIX * 4
    in_memory = open_cube(data, channel=channel, channel_units="km/s", pixel_scale_kpc=PIXEL_SCALE_KPC)
    reference = write_observation(chain(in_memory), tmp_path / "ref.zarr", progress=False)
    want = open_observation(reference).cube.flux.values
    for kind, path in _write_inputs(tmp_path, data, channel).items():
        cube = open_cube(path, block_bytes=budget, pixel_scale_kpc=PIXEL_SCALE_KPC)
        assert cube.flux.data.chunks[0] == (5,) * 8 + (1,), kind
        graph_bytes = len(cloudpickle.dumps(dict(cube.flux.data.__dask_graph__())))
        assert graph_bytes < data.nbytes / 4, f"{kind}: the data travel in the graph ({graph_bytes} bytes)"
        out = write_observation(chain(cube), tmp_path / f"from_{kind}.zarr", progress=False)
        np.testing.assert_allclose(open_observation(out).cube.flux.values, want, rtol=1e-6, atol=1e-7, err_msg=kind)


def test_moments_of_a_large_cube_stream_by_block():
    from rifs_xr import moments

    n_channel, block = 400, 10
    source = CountingSource(np.linspace(-400.0, 400.0, n_channel), block)
    cube = open_cube(source.array, channel=source.channel, channel_units="km/s", pixel_scale_kpc=PIXEL_SCALE_KPC,
                     chunks=block)
    maps = moments(cube)
    assert source.reads == {}
    monitor = HeldMemory()
    with monitor, dask.config.set(scheduler="threads", num_workers=2):
        computed = maps.compute()
    assert source.reads == {start: 1 for start in range(0, n_channel, block)}
    block_f64 = block * N_PIX * N_PIX * 8
    assert monitor.peak_held <= 12 * block_f64 < n_channel * N_PIX * N_PIX * 4
    assert np.isfinite(computed.velocity.values).any() and np.isfinite(computed.dispersion.values).any()
    whole = moments(cube.compute()).compute()  # numpy-backed: one block
    np.testing.assert_allclose(computed.velocity.values, whole.velocity.values, rtol=1e-12, atol=1e-9)
