"""The whole chain: observe(), convolve_seeing, the accessor, analytic truths."""

from __future__ import annotations

import dask
import numpy as np
import pytest
import xarray as xr
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import curve_fit
from scipy.signal import fftconvolve

import rifs_xr
from rifs_xr import LSF, IFUDesign, Noise, Placement, Seeing, observe, open_cube
from rifs_xr.errors import RifsError, UnitsError, ValidationError

Z = 0.03


def _boom(*args, **kwargs):
    raise AssertionError("computed while building the graph")


def _flat_cube(n_channel=3, n_pixels=200, scale_arcsec=0.25, value=1.0, chunks=None):
    kpc = scale_arcsec * Placement(redshift=Z).kpc_per_arcsec
    data = np.full((n_channel, n_pixels, n_pixels), value)
    return open_cube(data, channel=np.arange(n_channel) * 10.0, channel_units="km s-1", pixel_scale_kpc=kpc, chunks=chunks)


def _gaussian2d(xy, amp, x0, y0, sigma, base):
    x, y = xy
    return amp * np.exp(-0.5 * ((x - x0) ** 2 + (y - y0) ** 2) / sigma**2) + base


def _fit_fwhm(image, x, y):
    xx, yy = np.meshgrid(x, y)
    p0 = (1.0, 0.0, 0.0, 1.0, 0.0)
    popt, _ = curve_fit(_gaussian2d, (xx.ravel(), yy.ravel()), (image / image.max()).ravel(), p0=p0)
    return 2 * np.sqrt(2 * np.log(2)) * abs(popt[3])


@pytest.mark.filterwarnings("ignore::scipy.optimize.OptimizeWarning")
def test_point_source_fwhm_matches_independent_expectation():
    fwhm_seeing = 1.5
    scale = 0.1  # arcsec per input pixel
    n = 401  # odd: pixel 200 is centred on the field centre; 40" covers the N127 footprint
    kpc = scale * Placement(redshift=Z).kpc_per_arcsec
    data = np.zeros((1, n, n))
    data[0, n // 2, n // 2] = 1.0
    cube = open_cube(data, channel=[0.0], channel_units="km s-1", pixel_scale_kpc=kpc)
    design = IFUDesign.manga("N127")
    obs = observe(cube, design=design, redshift=Z, seeing=fwhm_seeing, lsf=None)
    image = obs.cube.flux.values[0]
    fwhm_obs = _fit_fwhm(image, obs.cube.x.values, obs.cube.y.values)

    # independent expectation: analytic double Gaussian (x) top-hat fibre, sampled at the fibres, then Shepard
    step = 0.02
    grid = np.arange(-8, 8 + step / 2, step)
    gx, gy = np.meshgrid(grid, grid)
    r2 = gx**2 + gy**2
    s1 = fwhm_seeing / (1.05 * 2 * np.sqrt(2 * np.log(2)))
    psf = 9 / 13 * np.exp(-0.5 * r2 / s1**2) / (2 * np.pi * s1**2) + 4 / 13 * np.exp(-0.5 * r2 / (2 * s1) ** 2) / (
        2 * np.pi * (2 * s1) ** 2
    )
    disc = (r2 < (1.984 / 2) ** 2).astype(float)
    fibre_response = fftconvolve(psf, disc, mode="same") * step**2  # flux in a fibre at offset (x, y) from the source
    interp = RegularGridInterpolator((grid, grid), fibre_response, bounds_error=False, fill_value=0.0)
    fibres = design.fibres()
    fx, fy = fibres.x.values, fibres.y.values
    fibre_flux = interp(np.column_stack([fy, fx]))
    xs = obs.cube.x.values
    sx, sy = np.meshgrid(xs, obs.cube.y.values)
    d2 = (sx.ravel()[:, None] - fx[None, :]) ** 2 + (sy.ravel()[:, None] - fy[None, :]) ** 2
    w = np.exp(-0.5 * d2 / 0.7**2) * (d2 <= 1.6**2)
    alpha = 0.25 / (np.pi * (1.984 / 2) ** 2)
    den = w.sum(axis=1)
    expected = np.where(den > 0, (w * alpha) @ fibre_flux / np.where(den > 0, den, 1), 0).reshape(sx.shape)
    fwhm_expected = _fit_fwhm(expected, xs, obs.cube.y.values)
    print(f"point source FWHM observed {fwhm_obs:.4f}\" expected {fwhm_expected:.4f}\"")
    # README: 2.650" observed, matching the independent calculation to 0.1 %.  The reference's own
    # discretisation (grid step 0.04/0.02/0.01") moves fwhm_expected by at most 0.0005" (0.02 %); the
    # measured difference is 0.0018" (0.068 %), so 0.1 % is asserted with that headroom.
    assert abs(fwhm_obs / fwhm_expected - 1) < 1e-3
    # the README's quoted numbers, to the digits it quotes
    assert fwhm_obs == pytest.approx(2.650, abs=5e-4)
    assert fwhm_expected == pytest.approx(2.648, abs=5e-4)


def test_uniform_sky_stays_uniform_with_seeing():
    cube = _flat_cube(n_pixels=200, scale_arcsec=0.25, value=2.0)  # 50" field, N61 footprint 22.5"
    obs = observe(cube, design="N61", redshift=Z, seeing=Seeing(fwhm_arcsec=1.4, model="moffat"), lsf=None)
    image = obs.cube.flux.values[1]
    xx, yy = np.meshgrid(obs.cube.x.values, obs.cube.y.values)
    inner = np.hypot(xx, yy) < 9.0
    expected = 2.0 * (0.5 / 0.25) ** 2  # brightness per input pixel x input pixels per 0.5" spaxel
    np.testing.assert_allclose(image[inner], expected, rtol=1e-9)


def test_observe_is_lazy_records_provenance_and_is_chunk_invariant():
    from rifs_xr.synthetic import exponential_disc

    galaxy = exponential_disc(n_pixels=48, galaxy_id="lazy", vlim_kms=200, delv_kms=10)
    noise = Noise(snr=10.0, reference_flux=1e6)
    with dask.config.set(scheduler=_boom):
        obs = galaxy.to_dataset(chunks=7).rifs.observe(design="N19", redshift=Z, seeing=1.5, noise=noise, seed=5)
    attrs = obs.cube.attrs
    for key in ("redshift", "cosmology", "seeing_model", "seeing_fwhm_arcsec", "design_name", "lsf_sigma_kms",
                "reconstruction_method", "seed", "rifs_xr_version", "noise_snr", "overlap"):
        assert key in attrs, key
    assert attrs["seed"] == 5 and attrs["design_name"] == "N19" and attrs["lsf_sigma_kms"] == 74.0
    other = observe(galaxy.to_dataset(chunks=40), design="N19", redshift=Z, seeing=1.5, noise=noise, seed=5)
    for name in ("flux", "ivar", "mask"):
        np.testing.assert_array_equal(obs.cube[name].values, other.cube[name].values)
    np.testing.assert_array_equal(obs.rss.flux.values, other.rss.flux.values)
    different = observe(galaxy.to_dataset(chunks=40), design="N19", redshift=Z, seeing=1.5, noise=noise, seed=6)
    assert not np.array_equal(different.rss.flux.values, obs.rss.flux.values)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_products_keep_the_input_precision(dtype):
    """float32 in, float32 products (as MaNGA's FLUX/IVAR); float64 stays float64; values agree to float32 precision."""
    from rifs_xr.synthetic import exponential_disc

    base = exponential_disc(n_pixels=48, galaxy_id="dtype", vlim_kms=200, delv_kms=10).to_dataset(chunks=9)
    cube = base.assign(flux=base.flux.astype(dtype))
    noise = Noise(snr=10.0, reference_flux=1e6)
    obs = observe(cube, design="N19", redshift=Z, seeing=1.5, lsf=LSF(sigma_kms=30.0), noise=noise, seed=2)
    for part in (obs.rss, obs.cube):
        assert part.flux.dtype == dtype and part.ivar.dtype == dtype
    if dtype == np.float32:
        ref = observe(base.assign(flux=base.flux.astype(np.float32).astype(np.float64)), design="N19", redshift=Z,
                      seeing=1.5, lsf=LSF(sigma_kms=30.0), noise=noise, seed=2)
        scale = float(np.abs(ref.cube.flux.values).max())
        np.testing.assert_allclose(obs.cube.flux.values, ref.cube.flux.values, rtol=2e-6, atol=1e-6 * scale)
        np.testing.assert_allclose(obs.rss.ivar.values, ref.rss.ivar.values, rtol=2e-6)


def test_reconstructed_variance_matches_monte_carlo():
    # every channel is an independent noise realisation of the same flat sky
    cube = _flat_cube(n_channel=1500, n_pixels=80, scale_arcsec=0.25, value=1.0, chunks=500)
    noise = Noise(snr=5.0, reference_flux=12.0)
    obs = observe(cube, design="N19", redshift=Z, seeing=None, lsf=None, noise=noise, seed=3)
    flux = obs.cube.flux.values
    ivar = obs.cube.ivar.values
    inner = (ivar[0] > 0) & (obs.cube.mask.values[0] == 0)
    var_mc = flux[:, inner].var(axis=0)
    var_pred = 1.0 / ivar[0, inner]
    assert np.allclose(ivar[:, inner], ivar[0, inner], rtol=1e-6)
    ratio = var_mc / var_pred
    assert abs(ratio.mean() - 1) < 0.03
    # and the RSS noise is unit-variance once normalised
    clean = observe(cube, design="N19", redshift=Z, seeing=None, lsf=None).rss.flux.values
    pulls = (obs.rss.flux.values - clean) * np.sqrt(obs.rss.ivar.values)
    assert abs(pulls.var() - 1) < 0.02 and abs(pulls.mean()) < 0.01


def test_convolve_seeing_is_lazy_and_matches_fused_operator():
    from rifs_xr.fibres import observe_fibres

    rng = np.random.default_rng(4)
    kpc = 0.2 * Placement(redshift=Z).kpc_per_arcsec
    cube = open_cube(rng.uniform(0, 1, (9, 90, 90)), channel=np.arange(9.0), channel_units="km s-1", pixel_scale_kpc=kpc, chunks=4)
    with dask.config.set(scheduler=_boom):
        blurred = rifs_xr.convolve_seeing(cube, 1.3, redshift=Z)
        via_accessor = cube.rifs.convolve_seeing(1.3, redshift=Z)
    assert blurred.flux.chunks[0] == (4, 4, 1)
    np.testing.assert_array_equal(blurred.flux.values, via_accessor.flux.values)
    design = IFUDesign.manga("N19")
    fused = observe_fibres(cube, design, redshift=Z, seeing=1.3).flux.values
    blurred.attrs.pop("pixel_scale_arcsec")
    explicit = observe_fibres(blurred, design, redshift=Z).flux.values
    np.testing.assert_allclose(fused, explicit, rtol=1e-10)


def test_wavelength_dependent_seeing_builds_per_block_operators():
    wave = np.linspace(4000.0, 9000.0, 12)
    kpc = 0.25 * Placement(redshift=Z).kpc_per_arcsec
    data = np.zeros((12, 121, 121))
    data[:, 60, 60] = 1.0
    cube = open_cube(data, channel=wave, channel_units="Angstrom", pixel_scale_kpc=kpc, chunks=5)
    seeing = Seeing(fwhm_arcsec=1.5, wavelength_dependent=True)
    design = xr.Dataset({"x": ("fibre", [0.0]), "y": ("fibre", [0.0]), "core_diameter": ("fibre", [1.984])})
    rss = rifs_xr.observe_fibres(cube, design, redshift=Z, seeing=seeing, seeing_tolerance=0.02)
    central = rss.flux.values[0]  # one fibre centred on the point source
    # redder channels have better seeing: the fibre gathers more of the point source
    assert np.all(np.diff(central) >= 0) and central[-1] > 1.1 * central[0]
    assert rss.attrs["fibre_operator_blocks"] > 3  # split further than the 3 memory chunks where the FWHM changes by > 2%
    assert rss.flux.chunks[1] == (5, 5, 2)  # the operator blocks' rows merged back to the input's chunks
    # each channel equals a constant-seeing operator at its block's mean wavelength, within the tolerance
    red = rifs_xr.observe_fibres(cube.isel(channel=[11]), design, redshift=Z, seeing=Seeing(fwhm_arcsec=seeing.fwhm_at(9000.0), wavelength_dependent=False))
    assert abs(central[-1] / red.flux.values[0, 0] - 1) < 0.02
    # tolerance 0: one operator per channel, exact
    exact = rifs_xr.observe_fibres(cube, design, redshift=Z, seeing=seeing, seeing_tolerance=0)
    assert exact.attrs["fibre_operator_blocks"] == 12
    np.testing.assert_allclose(exact.flux.values[0, -1], red.flux.values[0, 0], rtol=1e-12)


def test_netcdf_round_trip(tmp_path):
    obs = observe(_flat_cube(n_pixels=100), design="N7", redshift=Z, seeing=1.5)
    path = obs.to_netcdf(tmp_path / "obs.nc")
    cube = xr.open_dataset(path, group="cube", engine="h5netcdf")
    rss = xr.open_dataset(path, group="rss", engine="h5netcdf")
    np.testing.assert_array_equal(cube.flux.values, obs.cube.flux.values)
    np.testing.assert_array_equal(rss.flux.values, obs.rss.flux.values)
    assert cube.attrs["design_name"] == "N7" and cube.attrs["redshift"] == Z


def test_accessor_methods_delegate():
    cube = _flat_cube(n_pixels=100)
    obs = cube.rifs.observe(design="N7", redshift=Z, seeing=None, lsf=None)
    direct = observe(cube, design="N7", redshift=Z, seeing=None, lsf=None)
    np.testing.assert_array_equal(obs.cube.flux.values, direct.cube.flux.values)
    rss = cube.rifs.observe_fibres(IFUDesign.manga("N7"), redshift=Z)
    np.testing.assert_array_equal(rss.rifs.reconstruct().flux.values, direct.cube.flux.values)
    broadened = rss.rifs.apply_lsf(LSF(sigma_kms=30.0))
    assert broadened.flux.shape == rss.flux.shape


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"seeing": -1.0}, ValidationError, "fwhm"),
        ({"seeing": 25.0}, ValidationError, "fwhm"),
        ({"seeing": {"fwhm_arcsec": 1.0, "model": "airy"}}, ValidationError, "model"),
        ({"redshift": 0.0}, ValidationError, "redshift"),
        ({"redshift": -0.1}, ValidationError, "redshift"),
        ({"design": "N200"}, ValidationError, "N127"),
        ({"lsf": LSF(sigma_angstrom=2.0)}, UnitsError, "sigma_angstrom"),
        ({"lsf": -5.0}, ValidationError, "sigma"),
        ({"noise": 3.0}, ValidationError, "noise"),
        ({"reconstruction": "nearest"}, ValidationError, "method"),
        ({"grid": (8, 8)}, RifsError, "grid"),
        ({"seed": "abc"}, ValidationError, "seed"),
        ({"overlap": "approx"}, ValidationError, "overlap"),
    ],
)
def test_bad_configuration_fails_before_any_work(kwargs, error, match):
    cube = _flat_cube(n_pixels=100)
    options = {"design": "N7", "redshift": Z, "seeing": 1.5, **kwargs}
    with dask.config.set(scheduler=_boom):
        with pytest.raises(error, match=match):
            observe(cube, **options)


def test_lsf_needs_velocity_or_wavelength_axis():
    kpc = 0.25 * Placement(redshift=Z).kpc_per_arcsec
    cube = open_cube(np.ones((4, 100, 100)), channel=[1.0, 2.0, 3.0, 4.0], channel_units="Gyr", channel_type="age", pixel_scale_kpc=kpc)
    with pytest.raises(RifsError, match="velocity|wavelength"):
        observe(cube, design="N7", redshift=Z, seeing=1.5, lsf=LSF(sigma_kms=50.0))
    # without an LSF an age cube observes fine
    obs = observe(cube, design="N7", redshift=Z, seeing=1.5, lsf="auto")
    assert obs.cube.attrs["lsf"] == "none"


# -- issue 13 item 6: jitter is an astrometric error, unknown to the pipeline ---------------------------


def _point_source_cube(n_pixels=141, scale_arcsec=0.1):
    kpc = scale_arcsec * Placement(redshift=Z).kpc_per_arcsec
    data = np.zeros((1, n_pixels, n_pixels))
    data[0, n_pixels // 2, n_pixels // 2] = 1.0  # odd grid: this pixel's centre is the field centre
    return open_cube(data, channel=[0.0], channel_units="km s-1", pixel_scale_kpc=kpc)


def test_jittered_fibres_integrate_at_true_positions_and_reconstruct_at_nominal_ones():
    from scipy.stats import ncx2

    design = IFUDesign.manga("N7", jitter_arcsec=0.3)
    fwhm = 1.5
    seeing = Seeing(fwhm_arcsec=fwhm, model="gaussian")
    obs = observe(_point_source_cube(), design=design, redshift=Z, seeing=seeing, lsf=None, seed=5)
    rss = obs.rss.compute()
    nominal_x, nominal_y, _, _ = IFUDesign.manga("N7").positions()
    # the pipeline believes the nominal (dithered) positions; the truth is kept aside
    np.testing.assert_allclose(rss["x"].values, nominal_x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rss["y"].values, nominal_y, rtol=0, atol=1e-12)
    dx, dy = rss["x_true"].values - nominal_x, rss["y_true"].values - nominal_y
    assert np.hypot(dx, dy).min() > 0 and np.concatenate([dx, dy]).std() == pytest.approx(0.3, rel=0.5)
    assert rss["x_true"].attrs["units"] == "arcsec"
    # a point source through a Gaussian PSF into a circle of radius R at offset d: the Rice
    # distribution, P(r < R) = ncx2.cdf(R^2 / s^2, 2, d^2 / s^2) (Marcum Q-function)
    s = fwhm / (2 * np.sqrt(2 * np.log(2)))
    r = rss["core_diameter"].values / 2
    true_d2 = rss["x_true"].values ** 2 + rss["y_true"].values ** 2
    nominal_d2 = nominal_x**2 + nominal_y**2
    expected = ncx2.cdf(r**2 / s**2, 2, true_d2 / s**2)
    np.testing.assert_allclose(rss["flux"].values[:, 0], expected, rtol=0, atol=2e-3)
    assert np.abs(ncx2.cdf(r**2 / s**2, 2, nominal_d2 / s**2) - expected).max() > 0.02  # the test can tell
    # the cube is rebuilt from the nominal positions
    nominal_rss = rss.drop_vars(["x_true", "y_true"])
    truth_rss = rss.drop_vars(["x", "y"]).rename({"x_true": "x", "y_true": "y"})
    cube = obs.cube.flux.values
    np.testing.assert_allclose(cube, rifs_xr.reconstruct(nominal_rss, grid=cube.shape[1:]).flux.values, rtol=1e-12)
    assert np.abs(cube - rifs_xr.reconstruct(truth_rss, grid=cube.shape[1:]).flux.values).max() > 1e-3


# -- issue 13 item 9: seeing varies with wavelength by default for wavelength cubes -------------------


def _double_gaussian_fibre(fwhm, radius, offset=0.0):
    """Analytic fraction of a point source in a circle (Rice distribution) for the MaNGA double Gaussian."""
    from scipy.stats import ncx2

    s1 = fwhm / (1.05 * 2 * np.sqrt(2 * np.log(2)))  # Bottrell & Hani 2022 eq. 9-11
    return sum(w * ncx2.cdf(radius**2 / s**2, 2, offset**2 / s**2) for w, s in ((9 / 13, s1), (4 / 13, 2 * s1)))


def test_float_seeing_scales_as_lambda_to_the_minus_fifth_on_wavelength_cubes_by_default():
    wave = np.array([3700.0, 5400.0, 9000.0])
    kpc = 0.1 * Placement(redshift=Z).kpc_per_arcsec
    data = np.zeros((3, 141, 141))
    data[:, 70, 70] = 1.0
    cube = open_cube(data, channel=wave, channel_units="Angstrom", pixel_scale_kpc=kpc, frame="observed", redshift=Z)
    design = xr.Dataset({"x": ("fibre", [0.0, 1.5]), "y": ("fibre", [0.0, 0.0]), "core_diameter": ("fibre", [1.984] * 2)})
    rss = rifs_xr.observe_fibres(cube, design, redshift=Z, seeing=1.5, seeing_tolerance=0)
    assert rss.attrs["seeing_wavelength_dependent"] == 1
    # FWHM(lambda) = 1.5" (lambda / 5400 A)**(-1/5) (Kolmogorov; Fried 1966), MaNGA reference 5400 A
    for k, lam in enumerate(wave):
        fwhm = 1.5 * (lam / 5400.0) ** -0.2
        for f, offset in enumerate((0.0, 1.5)):
            expected = _double_gaussian_fibre(fwhm, 0.992, offset)
            assert rss.flux.values[f, k] == pytest.approx(expected, abs=2e-3)
    assert rss.flux.values[0, 2] - rss.flux.values[0, 0] > 0.05  # the test can tell
    # a Seeing without an explicit choice behaves the same; an explicit False keeps the FWHM constant
    auto = rifs_xr.observe_fibres(cube, design, redshift=Z, seeing=Seeing(fwhm_arcsec=1.5), seeing_tolerance=0)
    np.testing.assert_allclose(auto.flux.values, rss.flux.values, rtol=1e-12)
    flat = rifs_xr.observe_fibres(cube, design, redshift=Z, seeing=Seeing(fwhm_arcsec=1.5, wavelength_dependent=False))
    assert flat.attrs["seeing_wavelength_dependent"] == 0
    np.testing.assert_allclose(flat.flux.values[0], _double_gaussian_fibre(1.5, 0.992), atol=2e-3)
    np.testing.assert_allclose(flat.flux.values[:, 0], flat.flux.values[:, 2], rtol=1e-12)
    # the whole chain and the explicit convolution follow the same default
    obs = observe(cube, design="N7", redshift=Z, seeing=1.5, lsf=None)
    assert obs.rss.attrs["seeing_wavelength_dependent"] == 1 and obs.cube.attrs["seeing_wavelength_dependent"] == 1
    blurred = rifs_xr.convolve_seeing(cube, 1.5, redshift=Z)
    assert blurred.attrs["seeing_wavelength_dependent"] == 1
    peak = blurred.flux.values[:, 70, 70]
    assert peak[2] > peak[1] > peak[0]


def test_float_seeing_is_constant_on_velocity_cubes():
    cube = _point_source_cube()
    rss = rifs_xr.observe_fibres(cube, IFUDesign.manga("N7"), redshift=Z, seeing=1.5)
    assert rss.attrs["seeing_wavelength_dependent"] == 0
    with pytest.raises(ValidationError, match="wavelength-dependent seeing needs a wavelength cube"):
        rifs_xr.observe_fibres(cube, IFUDesign.manga("N7"), redshift=Z, seeing=Seeing(fwhm_arcsec=1.5, wavelength_dependent=True))


# -- issue 13 item 10: SAMI's defaults from the design ------------------------------------------------


def test_sami_design_gets_drizzle_with_a_half_drop_by_default_and_manga_keeps_shepard():
    galaxy = rifs_xr.synthetic.exponential_disc(n_pixels=60, galaxy_id="sami-default").to_dataset()
    sami = observe(galaxy, design=IFUDesign.sami(), redshift=Z, seeing=1.5, lsf=None)
    assert sami.cube.attrs["reconstruction_method"] == "drizzle"
    assert sami.cube.attrs["reconstruction_drop_fraction"] == 0.5  # Sharp et al. 2015
    # the same cube as an explicit SAMI reconstruction of the same RSS
    explicit = rifs_xr.reconstruct(sami.rss, rifs_xr.Reconstruction.sami())
    np.testing.assert_allclose(sami.cube.flux.values, explicit.flux.values, rtol=1e-12)
    manga = observe(galaxy, design="N19", redshift=Z, seeing=1.5, lsf=None)
    assert manga.cube.attrs["reconstruction_method"] == "shepard"
    # an explicit choice wins
    forced = observe(galaxy, design="sami", redshift=Z, seeing=1.5, lsf=None, reconstruction="shepard")
    assert forced.cube.attrs["reconstruction_method"] == "shepard"


def test_observed_dispersion_with_the_lsf_removed_equals_the_observation_without_lsf():
    # like with like (issue 13 item 12): the same observation with and without the 74 km/s MaNGA LSF gives
    # the same sigma* map once moments() removes the LSF the cube carries (lsf_sigma) in quadrature
    galaxy = rifs_xr.synthetic.exponential_disc(n_pixels=60, vlim_kms=900.0, galaxy_id="like").to_dataset()
    without = observe(galaxy, design="N19", redshift=Z, seeing=1.5, lsf=None).moments().compute()
    with_lsf = observe(galaxy, design="N19", redshift=Z, seeing=1.5).moments().compute()
    bright = without.surface_density > 0.05 * float(without.surface_density.max())
    assert int(bright.sum()) > 300
    ratio = (with_lsf.dispersion / without.dispersion).where(bright).values
    np.testing.assert_allclose(ratio[bright.values], 1.0, atol=1e-3)
    assert not with_lsf.dispersion_unresolved.values[bright.values].any()
