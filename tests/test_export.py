"""MaNGA DRP export of a survey store: the DAP's own readers and its survey bookkeeping are the reference.

A tiny spectral survey (one disc galaxy, N19, z = 0.03, MILES-HC spectra over 6128-6334 Angstrom of
the DRP LOG grid, noise on) is written to a store and exported; mangadap (sdss-mangadap) reads every
file: ``MaNGADataCube`` / ``MaNGARSS`` (flux, ivar, mask, wave, resolution against the store),
``Covariance.from_fits`` (the RCORREL table against ``rifs_xr.covariance``), and ``DRPComplete``
(what ``rundap`` builds from the drpall file and the directory layout).
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from astropy.io import fits
from click.testing import CliRunner

import rifs_xr
from rifs_xr import IFUDesign, Noise
from rifs_xr.cli import main
from rifs_xr.covariance import correlation, covariance
from rifs_xr.errors import ValidationError
from rifs_xr.io import open_observation
from rifs_xr.spectra import manga_wavelengths, read_template, synthesize_spectra
from rifs_xr.survey import ObservingOptions, export_manga, manga_identifiers, plan_survey, run_survey
from rifs_xr.survey import export as export_module
from rifs_xr.survey import rotate_cube
from rifs_xr.synthetic import exponential_disc
from shared_data import optional_import, shared_data

C_KMS = 299792.458
Z = 0.03
FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))


def quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    """(store, export result, galaxy, plan): two N19 observations of one galaxy, exported with its LOSVD."""
    root = tmp_path_factory.mktemp("export")
    galaxy = exponential_disc(n_pixels=30, pixel_scale_kpc=0.5, vlim_kms=500.0, delv_kms=20.0, galaxy_id="g1")
    template = dataclasses.replace(read_template(shared_data("mileshc/MILESHC_00.fits"), medium="air", fwhm_angstrom=2.5),
                                   flux_units="Lsun Angstrom-1 Msun-1")
    wave = manga_wavelengths()
    wave = wave[(wave > 5950.0 * (1 + Z)) & (wave < 6150.0 * (1 + Z))]  # contains the r-band 6231 A
    spectra = synthesize_spectra(galaxy.to_dataset(), template, redshift=Z, wave=wave)
    plan = plan_survey([{"galaxy_id": "g1", "r_eff_kpc": galaxy.r_half_kpc}], seed=0)
    plan["redshift"] = Z  # the spectra were synthesised at this redshift
    plan["design"] = "N19"
    store = str(root / "s.zarr")
    options = ObservingOptions(noise=Noise(snr=20.0, reference_flux=1.0))
    hooked = root / "hooked"
    result = quiet(run_survey, plan, store, galaxies={"g1": spectra}, client="synchronous", progress=False,
                   options=options, manga_fits=hooked)
    assert result.ok
    # pad=True: 206 channels padded to the 4563 of the DRP grid (pad="auto" would keep them: 4.5 % of the grid)
    exported = quiet(export_manga, store, root / "redux", losvd={"g1": galaxy}, pad=True)
    return store, exported, galaxy, plan, hooked


@pytest.fixture(scope="module")
def dap():
    optional_import("mangadap")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from mangadap.datacube import MaNGADataCube
        from mangadap.spectra import MaNGARSS
        from mangadap.util.covariance import Covariance
    return MaNGADataCube, MaNGARSS, Covariance


def _first(survey):
    store, exported, _, _, _ = survey
    obs_id = sorted(exported.files)[0]
    return store, obs_id, exported.files[obs_id], open_observation(store, f"obs/{obs_id}")


def test_layout_ids_and_drpall_read_by_drpcomplete(survey, tmp_path):
    store, exported, _, plan, hooked = survey
    optional_import("mangadap")
    from mangadap.survey.drpcomplete import DRPComplete

    assert exported.n_written == 2 and exported.n_skipped == 0
    root = Path(exported.directory) / exported.drpver
    ids = manga_identifiers(plan)
    for obs_id, files in exported.files.items():
        plate, ifu = int(ids.loc[obs_id, "plate"]), int(ids.loc[obs_id, "ifudesign"])
        stack = root / str(plate) / "stack"
        assert Path(files["cube"]) == stack / f"manga-{plate}-{ifu}-LOGCUBE.fits.gz"
        assert Path(files["rss"]) == stack / f"manga-{plate}-{ifu}-LOGRSS.fits.gz"
        assert Path(files["intrinsic"]) == stack / f"manga-{plate}-{ifu}-INTRINSIC.fits"
        assert plate >= 990000 and ifu // 100 == 19
        assert not [n for n in os.listdir(stack) if n.endswith(".tmp")]
    # the run_survey(manga_fits=...) hook wrote the same files (same mock ids)
    assert sorted(p.name for p in (hooked / "v3_1_1").rglob("*.fits*")) == sorted(p.name for p in root.rglob("*.fits*"))
    # what rundap does first: DRPComplete from the drpall file and the directory layout
    analysis = tmp_path / "analysis"
    (analysis / "common").mkdir(parents=True)
    drpc = quiet(DRPComplete, drpver="v3_1_1", redux_path=str(root), dapver="test", analysis_path=str(analysis))
    quiet(drpc.update)
    assert drpc.nobs == 2
    table = drpc.hdu["DRPC"].data
    assert sorted(zip(table["PLATE"], table["IFUDESIGN"])) == sorted(zip(ids["plate"], ids["ifudesign"]))
    assert np.all(table["MODES"] == 2)  # CUBE and RSS found for each
    np.testing.assert_allclose(table["VEL"], Z * C_KMS)
    rows = plan.set_index("obs_id")
    for p, i, reff in zip(table["PLATE"], table["IFUDESIGN"], table["REFF"]):
        obs_id = ids.index[(ids["plate"] == p) & (ids["ifudesign"] == i)][0]
        assert reff == pytest.approx(rows.loc[obs_id, "r_eff_arcsec"])
    assert np.all(drpc.can_analyze())
    # what rundap then hands to manga_dap: one config per cube, read by MaNGADataCube.from_config
    from mangadap.datacube import MaNGADataCube

    cfg = tmp_path / "one.toml"
    quiet(drpc.write_config, str(cfg), plate=int(table["PLATE"][0]), ifudesign=int(table["IFUDESIGN"][0]))
    cube = quiet(MaNGADataCube.from_config, str(cfg))
    assert cube.meta["z"] == pytest.approx(Z) and (cube.plate, cube.ifudesign) == (table["PLATE"][0], table["IFUDESIGN"][0])
    # the DAP's documented route without a cluster queue: write_dap_config -a drpall, then manga_dap -c
    from mangadap.scripts.write_dap_config import WriteDapConfig

    for obs_id in ids.index:
        cfg = tmp_path / f"{obs_id}.toml"
        args = [str(ids.loc[obs_id, "plate"]), str(ids.loc[obs_id, "ifudesign"]), str(cfg), "-a", exported.drpall,
                "--redux_path", str(root), "--drpver", "v3_1_1", "-o"]
        quiet(WriteDapConfig.main, WriteDapConfig.parse_args(args))
        cube = quiet(MaNGADataCube.from_config, str(cfg))
        assert cube.meta["reff"] == pytest.approx(rows.loc[obs_id, "r_eff_arcsec"]) and cube.meta["z"] == pytest.approx(Z)


def test_cube_read_by_dap_equals_the_store(survey, dap):
    MaNGADataCube, _, _ = dap
    _, _, files, obs = _first(survey)
    cube = obs.cube.compute()
    dc = quiet(MaNGADataCube, files["cube"])
    wave = manga_wavelengths()
    np.testing.assert_allclose(dc.wave, wave, rtol=1e-12)
    k0 = int(np.argmin(np.abs(wave - cube.channel.values[0])))
    data = slice(k0, k0 + cube.sizes["channel"])
    np.testing.assert_allclose(dc.wave[data], cube.channel.values, rtol=1e-12)
    order = ("x", "y", "channel")
    flux = cube.flux.transpose(*order).values
    np.testing.assert_allclose(dc.flux[:, :, data], np.nan_to_num(flux), rtol=1e-6, atol=1e-6 * np.nanmax(abs(flux)))
    ivar = cube.ivar.transpose(*order).values
    np.testing.assert_allclose(dc.ivar[:, :, data], np.nan_to_num(ivar), rtol=1e-6, atol=1e-6 * np.nanmax(ivar))
    np.testing.assert_array_equal(dc.mask[:, :, data], cube.mask.transpose(*order).values)
    # padded channels: no data, NOCOV | DONOTUSE, and the DAP's own bitmask calls them DONOTUSE
    pad = np.ones(wave.size, bool)
    pad[data] = False
    assert pad.sum() == 4563 - cube.sizes["channel"]
    assert np.all(dc.mask[:, :, pad] == (1 | 1024))
    assert np.all(dc.bitmask.flagged(dc.mask[:, :, pad], "DONOTUSE"))
    assert np.all(dc.flux[:, :, pad] == 0) and np.all(dc.ivar[:, :, pad] == 0)
    # resolution: the DAP reads LSFPRE (pre-pixelisation sigma) = the store's lsf_sigma
    sigma = cube.lsf_sigma.values
    np.testing.assert_allclose(dc.sres[0, 0, data], cube.channel.values / (FWHM_PER_SIGMA * sigma), rtol=1e-6)
    assert dc.sres_ext == "LSFPRE"
    quiet(dc.load_rss)  # what the DAP does to compute covariances: the RSS read with the cube's LSFPRE
    np.testing.assert_allclose(np.ma.getdata(dc.rss.sres)[0, data], cube.channel.values / (FWHM_PER_SIGMA * sigma), rtol=1e-6)
    with fits.open(files["cube"]) as hdul:
        names = [h.name for h in hdul]
        for ext in ("LSFPRE", "PRESPECRES", "SPECRES", "SPECRESD", "PRESPECRESD", "GPSF", "RPSF", "IPSF", "ZPSF", "RCORREL"):
            assert ext in names
        np.testing.assert_allclose(hdul["PRESPECRES"].data[data], cube.channel.values / (FWHM_PER_SIGMA * sigma), rtol=1e-12)
        assert np.all(hdul["PRESPECRES"].data > 0)  # defined over the whole grid, as the DRP's
        assert hdul[0].header["PADLO"] == k0 and hdul[0].header["MANGAID"] == "99-0"


def test_rss_read_by_dap_equals_the_store(survey, dap):
    _, MaNGARSS, _ = dap
    _, _, files, obs = _first(survey)
    rss = obs.rss.compute()
    dr = quiet(MaNGARSS, files["rss"])
    wave = manga_wavelengths()
    k0 = int(np.argmin(np.abs(wave - rss.channel.values[0])))
    data = slice(k0, k0 + rss.sizes["channel"])
    np.testing.assert_allclose(dr.wave, wave, rtol=1e-12)
    np.testing.assert_allclose(dr.flux[:, data], rss.flux.values, rtol=1e-6, atol=1e-6 * float(abs(rss.flux).max()))
    np.testing.assert_allclose(dr.ivar[:, data], rss.ivar.values, rtol=1e-6, atol=1e-6 * float(rss.ivar.max()))
    assert not np.any(dr.bitmask.flagged(dr.mask[:, data], "3DREJECT"))
    pad = np.ones(wave.size, bool)
    pad[data] = False
    assert np.all(dr.bitmask.flagged(dr.mask[:, pad], "3DREJECT")) and np.all(dr.ivar[:, pad] == 0)
    sres = np.ma.getdata(dr.sres)
    np.testing.assert_allclose(sres[0, data], rss.channel.values / (FWHM_PER_SIGMA * rss.lsf_sigma.values), rtol=1e-6)


def test_correlation_read_by_dap_equals_rifs_covariance(survey, dap):
    MaNGADataCube, _, Covariance = dap
    _, _, files, obs = _first(survey)
    with fits.open(files["cube"]) as hdul:
        channel = int(hdul["RCORREL"].header["BBINDEX"]) - int(hdul[0].header["PADLO"])
        read = quiet(Covariance.from_fits, hdul, ivar_ext=None, covar_ext="RCORREL", impose_triu=True,
                     correlation=True, quiet=True)
        assert abs(hdul["RCORREL"].header["BBWAVE"] - 6231.0) < 6231.0 * 2.4e-4
    assert channel == int(np.argmin(np.abs(obs.cube.channel.values - 6231.0)))
    # ours (spaxel order y-major) in the DRP's x-major order: index i*nx + j -> j*ny + i
    ny, nx = obs.cube.sizes["y"], obs.cube.sizes["x"]
    rho = correlation(covariance(obs, channel)).toarray()
    perm = (np.arange(ny * nx) % nx) * ny + np.arange(ny * nx) // nx
    expected = np.zeros_like(rho)
    expected[np.ix_(perm, perm)] = rho
    np.testing.assert_allclose(read.full().toarray(), expected, rtol=1e-12, atol=1e-14)
    dc = quiet(MaNGADataCube, files["cube"], covar_ext="RCORREL")
    assert dc.covar is not None


def test_psf_images_and_fwhm_keys(survey):
    _, _, files, obs = _first(survey)
    seeing = float(obs.cube.attrs["seeing_fwhm_arcsec"])
    with fits.open(files["cube"]) as hdul:
        fwhm = {b: hdul[0].header[f"{b}FWHM"] for b in "GRIZ"}
        for b in "GRIZ":
            image = hdul[f"{b}PSF"].data.astype(float)
            assert image.sum() == pytest.approx(1.0, rel=1e-5)
            ny, nx = image.shape
            iy, ix = np.unravel_index(np.argmax(image), image.shape)
            assert abs(iy + 0.5 - ny / 2) <= 1 and abs(ix + 0.5 - nx / 2) <= 1  # at the IFU centre
            assert hdul[f"{b}PSF"].header["FWHM"] == fwhm[b]
    # MaNGA's seeing falls with wavelength as lambda**-0.2, so do the reconstructed PSFs; fibres (2")
    # and the Shepard kernel broaden them: reconstructed 2.3-2.7" for 1.5" seeing (Law et al. 2015, §6)
    assert fwhm["G"] > fwhm["R"] > fwhm["I"] > fwhm["Z"]
    for b, w in zip("GRIZ", (4770.0, 6231.0, 7625.0, 9134.0)):
        atmosphere = seeing * (w / 5400.0) ** -0.2
        assert atmosphere + 0.5 < fwhm[b] < atmosphere + 1.6


def test_intrinsic_product_in_store_and_file(survey):
    store, obs_id, files, obs = _first(survey)
    galaxy, plan = survey[2], survey[3]
    group = xr.open_zarr(store, group=f"obs/{obs_id}/intrinsic", consolidated=False)
    assert group.attrs["galaxy_id"] == "g1" and group.attrs["redshift"] == Z
    row = plan.set_index("obs_id").loc[obs_id]
    assert group.attrs["row_seed"] == int(row["seed"]) and group.attrs["seeing_fwhm_arcsec"] == row["seeing_fwhm_arcsec"]
    for prefix in ("placed", "seeing", "observed"):
        assert {f"{prefix}_velocity", f"{prefix}_dispersion", f"{prefix}_surface_density"} <= set(group.data_vars)
    assert group["observed_velocity"].shape == (obs.cube.sizes["y"], obs.cube.sizes["x"])
    # the seeing redistributes but conserves the surface density (sum over the same grid)
    placed, blurred = group["placed_surface_density"].values, group["seeing_surface_density"].values
    assert np.nansum(blurred) == pytest.approx(np.nansum(placed), rel=0.02)
    # the velocity field of the disc: placed velocities span +- the disc's projected rotation
    v = group["placed_velocity"].values
    assert np.nanmax(v) > 50 and np.nanmin(v) < -50
    # the observed maps: the same fibres, dithers, seeing and reconstruction on the LOSVD, without noise or LSF
    design = IFUDesign.preset(str(row["design"])).rotated(float(row["bundle_rotation_deg"]))
    losvd = rotate_cube(galaxy.to_dataset(), row["cube_rotation_deg"])
    assert group.attrs["reconstruction_method"] == "shepard"  # run_survey(manga_fits=): the DRP's reconstruction
    direct = rifs_xr.observe(losvd, design=design, redshift=Z, seeing=float(row["seeing_fwhm_arcsec"]), lsf=None,
                             noise=None, reconstruction=rifs_xr.Reconstruction.manga(drp_compatible=True),
                             seed=int(row["seed"]), outside="mask")
    expected = rifs_xr.moments(direct.cube.compute())
    for name in ("velocity", "dispersion", "surface_density"):
        np.testing.assert_allclose(group[f"observed_{name}"].values, expected[name].values, rtol=1e-10, equal_nan=True)
        np.testing.assert_allclose(group[f"placed_{name}"].values, rifs_xr.moments(losvd)[name].values, rtol=1e-10,
                                   equal_nan=True)
    with fits.open(files["intrinsic"]) as hdul:
        assert hdul[0].header["RIFSPROD"] == "intrinsic" and hdul[0].header["REDSHIFT"] == Z
        np.testing.assert_allclose(hdul["OBSERVED_VELOCITY"].data, group["observed_velocity"].values, rtol=1e-6)


def test_rerun_skips_complete_files_and_an_interrupt_leaves_no_file(survey, tmp_path, monkeypatch):
    store, exported, galaxy, _, _ = survey
    stamps = {p: os.stat(p).st_mtime_ns for f in exported.files.values() for p in f.values()}
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # run_survey(manga_fits=) surveyed on the DRP grid: no warning
        again = export_manga(store, exported.directory, losvd={"g1": galaxy}, pad=True)
    assert again.n_written == 0 and again.n_skipped == 2 and again.rebuilt == ()
    assert {p: os.stat(p).st_mtime_ns for p in stamps} == stamps

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("rifs_xr.io.fits_stream.shutil.copyfileobj", interrupted)  # inside the gzip of the cube
    with pytest.raises(KeyboardInterrupt):
        quiet(export_manga, store, tmp_path / "cut", obs_ids=[sorted(exported.files)[0]])
    left = [p for p in (tmp_path / "cut").rglob("*") if p.is_file()]
    assert left == []  # neither a complete-looking file nor a temporary one
    monkeypatch.undo()
    done = quiet(export_manga, store, tmp_path / "cut", obs_ids=[sorted(exported.files)[0]])
    assert done.n_written == 1 and Path(done.drpall).exists()


def test_cli_export(survey, tmp_path):
    store = survey[0]
    result = quiet(CliRunner().invoke, main, ["export", store, "--manga", str(tmp_path / "m")])
    assert result.exit_code == 0, result.output
    assert "2 exported" in result.output and "own channels" in result.output  # pad auto: 206 of 4563 channels
    assert len(list((tmp_path / "m" / "v3_1_1").rglob("*-LOGCUBE.fits.gz"))) == 2
    for path in (tmp_path / "m" / "v3_1_1").rglob("*-LOGCUBE.fits.gz"):
        with fits.open(path) as hdul:
            assert hdul[0].header["PADLO"] == hdul[0].header["PADHI"] == 0
    padded = quiet(CliRunner().invoke, main, ["export", store, "--manga", str(tmp_path / "p"), "--pad", "always", "-q"])
    assert padded.exit_code == 0, padded.output
    for path in (tmp_path / "p" / "v3_1_1").rglob("*-LOGCUBE.fits.gz"):
        with fits.open(path) as hdul:
            assert hdul["WAVE"].data.size == 4563
    bad = quiet(CliRunner().invoke, main, ["export", store, "--manga", str(tmp_path / "n"), "--obs", "nope"])
    assert bad.exit_code == 2 and "nope" in bad.output
    short = quiet(CliRunner().invoke, main, ["export", store, "--manga", str(tmp_path / "s"), "--no-pad", "-q"])
    assert short.exit_code == 0, short.output
    for path in (tmp_path / "s" / "v3_1_1").rglob("*-LOG*.fits.gz"):
        with fits.open(path) as hdul:
            assert hdul["WAVE"].data.size == open_observation(store, f"obs/{sorted(survey[1].files)[0]}").cube.sizes["channel"]


def test_velocity_store_is_refused_before_writing(tmp_path):
    galaxy = exponential_disc(n_pixels=24, vlim_kms=200.0, delv_kms=20.0, galaxy_id="v")
    plan = plan_survey([{"galaxy_id": "v", "r_eff_kpc": galaxy.r_half_kpc}], seed=1).iloc[:1]
    store = str(tmp_path / "v.zarr")
    quiet(run_survey, plan, store, galaxies=[galaxy], client="synchronous", progress=False)
    with pytest.raises(ValidationError, match="velocity"):
        export_manga(store, tmp_path / "out")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.fits*"))
    with pytest.raises(ValidationError, match="manga_fits"):
        run_survey(plan, store, galaxies=[galaxy], client="synchronous", progress=False, manga_fits=3)


def test_noise_free_store_is_refused_before_writing(tmp_path):
    """A survey without noise has no ivar: export and run_survey(manga_fits=) refuse it before writing a file."""
    wave = manga_wavelengths()[1000:1040]
    yy, xx = np.mgrid[:24, :24]
    image = np.exp(-((xx - 11.5) ** 2 + (yy - 11.5) ** 2) / 30.0)
    cube = rifs_xr.open_cube(image[None] * np.ones(wave.size)[:, None, None], channel=wave, channel_units="Angstrom",
                             pixel_scale_kpc=0.5, frame="observed", redshift=Z, attrs={"galaxy_id": "q"})
    plan = plan_survey([{"galaxy_id": "q", "r_eff_kpc": 2.0}], seed=1).iloc[:1]
    plan["redshift"], plan["design"] = Z, "N19"
    store = str(tmp_path / "q.zarr")
    assert quiet(run_survey, plan, store, galaxies={"q": cube}, client="synchronous", progress=False).ok
    with pytest.raises(ValidationError, match="no ivar"):
        export_manga(store, tmp_path / "out")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.fits*"))
    with pytest.raises(ValidationError, match="manga_fits needs noise"):
        run_survey(plan, str(tmp_path / "r.zarr"), galaxies={"q": cube}, client="synchronous", progress=False,
                   manga_fits=tmp_path / "redux")
    assert not (tmp_path / "r.zarr").exists() and not (tmp_path / "redux").exists()


def test_identifiers_are_unique_and_deterministic():
    rows = [{"galaxy_id": f"g{k}", "r_eff_kpc": 3.0} for k in range(40)]
    plan = plan_survey(rows, seed=2)
    a, b = manga_identifiers(plan), manga_identifiers(plan.sample(frac=1.0, random_state=1))
    assert a["plateifu"].is_unique and len(a) == len(plan)
    assert a.sort_index().equals(b.sort_index())
    assert set(a["mangaid"]) == {f"99-{k}" for k in range(40)}
    assert export_module.DEFAULT_DRPVER == "v3_1_1"


def test_export_runs_on_the_active_dask_client(survey, tmp_path):
    distributed = pytest.importorskip("distributed")
    store, exported, galaxy, _, _ = survey
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None) as client:
        with distributed.get_task_stream(client) as stream:
            result = quiet(export_manga, store, tmp_path / "d", losvd={"g1": galaxy}, pad=True)
    assert result.n_written == 2
    assert sum(str(t["key"]).startswith("export_observation") for t in stream.data) == 2
    for obs_id, files in result.files.items():  # the same bytes as the export made here
        for kind in ("cube", "rss"):
            with fits.open(files[kind]) as a, fits.open(exported.files[obs_id][kind]) as b:
                np.testing.assert_array_equal(a["FLUX"].data, b["FLUX"].data)


def test_linear_grid_padded_to_the_lincube_grid_and_read_by_dap(tmp_path, dap):
    MaNGADataCube, _, _ = dap
    from rifs_xr import LSF, observe
    from rifs_xr.io import MANGA_FLUX_UNITS, open_cube, to_manga_fits

    wave = 3622.0 + np.arange(1000, 1030, dtype=float)  # 30 channels of the DRP LIN grid
    yy, xx = np.mgrid[:32, :32]
    image = np.exp(-((xx - 15.5) ** 2 + (yy - 15.5) ** 2) / 40.0) + 0.05
    cube = open_cube(image[None] * np.ones(wave.size)[:, None, None], channel=wave, channel_units="Angstrom",
                     pixel_scale_kpc=0.5, frame="observed", flux_units=MANGA_FLUX_UNITS, attrs={"galaxy_id": "lin"},
                     chunks=7)
    obs = observe(cube, design="N19", redshift=0.03, seeing=1.5, lsf=LSF(resolving_power=2000.0),
                  noise=Noise(snr=20.0, reference_flux=0.5), seed=3)
    path = quiet(to_manga_fits, obs, tmp_path, plate=990002, ifudesign=1902, pad_to_drp=True, lsfpre=True)
    assert path.name == "manga-990002-1902-LINCUBE.fits.gz"
    dc = quiet(MaNGADataCube, str(path))
    assert not dc.log and dc.wave.size == 6732
    np.testing.assert_allclose(dc.wave, 3622.0 + np.arange(6732), rtol=1e-12)
    assert np.all(dc.mask[:, :, :1000] == 1025) and np.all(dc.mask[:, :, 1030:] == 1025)
    np.testing.assert_allclose(dc.flux[:, :, 1000:1030], np.nan_to_num(obs.cube.flux.transpose("x", "y", "channel").values),
                               rtol=1e-6, atol=1e-6)
    with pytest.raises(ValidationError, match="DRP"):
        to_manga_fits(obs.cube.assign_coords(channel=obs.cube.channel + 0.5), tmp_path / "x.fits", plate=990002,
                      ifudesign=1903, pad_to_drp=True)
    assert not (tmp_path / "x.fits").exists()
