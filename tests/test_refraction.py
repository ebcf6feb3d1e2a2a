"""Differential atmospheric refraction (issue 16): formulas against erfa, and the DAR-corrected centroid.

References: erfa (SOFA) ``refco`` (R = A tan z + B tan^3 z, Green 1987 / Hohenkerk & Sinclair 1985) for the
refraction, ``hd2ae``/``hd2pa`` for the zenith distance and parallactic angle; a point source's centroid.
"""

from __future__ import annotations

import dask
import erfa
import numpy as np
import pytest

import rifs_xr
from rifs_xr.errors import ValidationError
from rifs_xr.io import open_cube
from rifs_xr.placement import Placement
from rifs_xr.refraction import Refraction, isa_pressure_hpa
from rifs_xr.kernels.refraction import differential_refraction_arcsec, zenith_parallactic_deg

Z = 0.03
ARCSEC = 180.0 * 3600.0 / np.pi


def _boom(*args, **kwargs):
    raise AssertionError("computed while building the graph")


def _erfa_water_vapour_hpa(temperature_c: float, pressure_hpa: float, rh: float) -> float:
    """The water-vapour pressure erfa.refco derives from a relative humidity (its own formula, SOFA refco.c)."""
    ps = 10 ** ((0.7859 + 0.03477 * temperature_c) / (1 + 0.00412 * temperature_c)) * (
        1 + pressure_hpa * (4.5e-6 + 6e-10 * temperature_c**2))
    return rh * ps / (1 - (1 - rh) * ps / pressure_hpa)


@pytest.mark.parametrize("zenith_deg", [10.0, 35.0, 55.0])
@pytest.mark.parametrize("conditions", [(10.0, 720.0, 0.3), (0.0, 880.0, 0.6), (20.0, 1013.25, 0.1)])
def test_differential_refraction_matches_erfa(zenith_deg, conditions):
    t, p, rh = conditions
    lam = np.array([3600.0, 4000.0, 4861.0, 6563.0, 8000.0, 10300.0])
    tz = np.tan(np.radians(zenith_deg))
    a_ref, b_ref = erfa.refco(p, t, rh, 0.54)
    expected = []
    for wl in lam:
        a, b = erfa.refco(p, t, rh, wl / 1e4)
        expected.append(((a - a_ref) * tz + (b - b_ref) * tz**3) * ARCSEC)
    got = differential_refraction_arcsec(lam, 5400.0, np.array([tz]), temperature_c=t, pressure_hpa=p,
                                         water_vapour_hpa=_erfa_water_vapour_hpa(t, p, rh))[0]
    # two independent dispersion fits (Edlen 1953 vs erfa's): 1.5% of the offset, 2 mas
    np.testing.assert_allclose(got, expected, rtol=0.015, atol=0.002)


def test_zenith_and_parallactic_angle_match_erfa():
    ha = np.array([-60.0, -20.0, 0.0, 15.0, 45.0])
    for dec, lat in ((20.0, 32.7803), (-40.0, -31.2773), (60.0, 32.7803)):
        z, q = zenith_parallactic_deg(ha, dec, lat)
        _, el = erfa.hd2ae(np.radians(ha), np.radians(dec), np.radians(lat))
        pa = erfa.hd2pa(np.radians(ha), np.radians(dec), np.radians(lat))
        np.testing.assert_allclose(z, 90.0 - np.degrees(el), atol=1e-9)
        np.testing.assert_allclose(q, np.degrees(pa), atol=1e-9)


def test_refraction_config_geometry_dicts_and_errors():
    dar = Refraction(hour_angle_deg=[-10.0, 0.0, 10.0], declination_deg=20.0, site="manga")
    assert dar.site == "apo" and abs(dar.latitude - 32.7803) < 1e-12
    assert abs(dar.pressure - isa_pressure_hpa(2788.0)) < 1e-12
    z, q = dar.geometry(3)
    assert z[0] == pytest.approx(z[2]) and q[0] == pytest.approx(-q[2]) and q[1] == 0.0
    assert Refraction.from_dict(dar.to_dict()) == dar
    assert None not in dar.to_dict().values()  # TOML has no null
    bare = Refraction(hour_angle_deg=5.0, declination_deg=10.0, site=None, latitude_deg=-24.6)
    assert bare.to_dict()["site"] == "none" and Refraction.from_dict(bare.to_dict()) == bare
    assert bare.pressure == 1013.25
    direct = Refraction(airmass=1.2, parallactic_angle_deg=[0.0, 90.0])
    np.testing.assert_allclose(direct.airmasses(2), [1.2, 1.2])
    dx, dy = direct.offsets_arcsec(np.array([4000.0, 5400.0]), 2)
    assert dx[0, 0] == pytest.approx(0.0, abs=1e-12) and dy[0, 0] > 0  # q = 0: blue light displaced north
    assert dx[1, 0] < 0 and dy[1, 0] == pytest.approx(0.0, abs=1e-12)  # q = 90: east (-x)
    assert np.all(dx[:, 1] == 0) and np.all(dy[:, 1] == 0)
    with pytest.raises(ValidationError, match="exactly one"):
        Refraction(hour_angle_deg=0.0, declination_deg=0.0, airmass=1.1, parallactic_angle_deg=0.0)
    with pytest.raises(ValidationError, match="declination_deg"):
        Refraction(hour_angle_deg=0.0)
    with pytest.raises(ValidationError, match="design has 3"):
        Refraction(airmass=[1.1, 1.2], parallactic_angle_deg=[0.0, 1.0]).geometry(3)
    with pytest.raises(ValidationError, match="zenith distances"):
        Refraction(hour_angle_deg=80.0, declination_deg=-60.0)
    with pytest.raises(ValidationError, match="site"):
        Refraction(airmass=1.1, parallactic_angle_deg=0.0, site="mars")


def _point_source_cube(n_channel: int = 90, n: int = 81, chunks: int | None = 23):
    lam = np.linspace(3600.0, 10300.0, n_channel)
    scale_kpc = 0.25 / Placement(redshift=Z).arcsec_per_pixel(1.0)  # 0.25" pixels
    yy, xx = np.mgrid[0:n, 0:n] + 0.5
    image = np.exp(-((xx - n / 2) ** 2 + (yy - n / 2) ** 2) / (2 * 0.6**2))
    cube = open_cube(np.broadcast_to(image, (n_channel, n, n)).copy(), channel=lam, channel_units="Angstrom",
                     pixel_scale_kpc=scale_kpc, frame="observed", redshift=Z)
    return (cube.chunk({"channel": chunks}) if chunks else cube), lam


def _centroids(cube):
    flux = cube.flux.values
    total = flux.sum(axis=(1, 2))
    return (flux.sum(axis=1) * cube.x.values).sum(axis=1) / total, (flux.sum(axis=2) * cube.y.values).sum(axis=1) / total


def test_point_source_centroid_is_corrected_while_fibres_drift():
    cube, lam = _point_source_cube()
    dar = Refraction(hour_angle_deg=[25.0, 30.0, 35.0], declination_deg=0.0)  # airmass 1.31-1.45 at APO
    with dask.config.set(scheduler=_boom):
        obs = rifs_xr.observe(cube, design="N19", redshift=Z, seeing=1.5, lsf=None, refraction=dar)
    assert obs.rss.x.dims == ("fibre", "channel") and obs.cube.attrs["reconstruction_positions"] == "per channel"
    # raw fibre positions drift by erfa's differential refraction along each exposure's parallactic angle
    t, p = dar.temperature_c, dar.pressure
    z, q = zenith_parallactic_deg(np.array([25.0, 30.0, 35.0]), 0.0, 32.7803)
    _, el = erfa.hd2ae(np.radians([25.0, 30.0, 35.0]), 0.0, np.radians(32.7803))
    tz = 1 / np.tan(el)
    rh = dar.water_vapour_hpa / (10 ** ((0.7859 + 0.03477 * t) / (1 + 0.00412 * t)))  # ~RH; vapour term is < 1 mas
    a_ref, b_ref = erfa.refco(p, t, rh, 0.54)
    coeff = np.array([erfa.refco(p, t, rh, wl / 1e4) for wl in lam])
    expected = ARCSEC * ((coeff[:, 0] - a_ref)[None] * tz[:, None] + (coeff[:, 1] - b_ref)[None] * tz[:, None] ** 3)
    exposure = obs.rss.exposure.values
    for e in range(3):
        row = int(np.flatnonzero(exposure == e)[0])
        moved_x = obs.rss.x.values[row] - obs.rss.x.values[row, np.argmin(abs(lam - 5400))]
        moved_y = obs.rss.y.values[row] - obs.rss.y.values[row, np.argmin(abs(lam - 5400))]
        qr = np.radians(q[e])
        # fibres move opposite to the image: -Delta R (-sin q, cos q)
        shift = expected[e] - expected[e, np.argmin(abs(lam - 5400))]
        np.testing.assert_allclose(moved_x, shift * np.sin(qr), atol=0.015 * np.abs(shift).max())
        np.testing.assert_allclose(moved_y, -shift * np.cos(qr), atol=0.015 * np.abs(shift).max())
    assert np.ptp(expected[2]) > 1.5  # the drift across the band is large (arcsec) ...
    cx, cy = _centroids(obs.cube)
    assert np.ptp(cx) < 0.05 and np.ptp(cy) < 0.05  # ... and the reconstructed centroid stays put
    # reconstructing at the nominal positions (no DAR correction) leaves the drift in the cube
    static = obs.rss.assign_coords(x=("fibre", _nominal(obs.rss, "x", lam)),
                                   y=("fibre", _nominal(obs.rss, "y", lam)))
    ux, uy = _centroids(rifs_xr.reconstruct(static, "manga", grid=obs.cube.flux.shape[1:]))
    assert np.hypot(np.ptp(ux), np.ptp(uy)) > 1.0


def _nominal(rss, name, lam):
    return rss[name].values[:, int(np.argmin(abs(lam - 5400.0)))]


def test_dar_is_chunk_invariant_and_refuses_velocity_cubes():
    cube, _ = _point_source_cube(n_channel=40, chunks=7)
    other, _ = _point_source_cube(n_channel=40, chunks=None)
    dar = Refraction(airmass=[1.3, 1.4, 1.5], parallactic_angle_deg=[-30.0, 0.0, 30.0])
    a = rifs_xr.observe(cube, design="N19", redshift=Z, seeing=1.5, lsf=None, refraction=dar)
    b = rifs_xr.observe(other, design="N19", redshift=Z, seeing=1.5, lsf=None, refraction=dar.to_dict())
    np.testing.assert_array_equal(a.rss.flux.values, b.rss.flux.values)
    np.testing.assert_allclose(a.cube.flux.values, b.cube.flux.values, rtol=1e-12, atol=1e-15)
    assert a.cube.attrs["refraction_exposure_airmass"] == pytest.approx([1.3, 1.4, 1.5])
    # the operator blocks (finer than the input's 7-channel chunks) are merged back: the later stages run per input block
    assert max(a.rss.flux.chunks[1]) <= 7 and len(a.rss.flux.chunks[1]) <= 2 * len(cube.flux.chunks[0])
    # a finer tolerance changes the fibre fluxes by little (the block approximation converges)
    fine = rifs_xr.observe(other, design="N19", redshift=Z, seeing=1.5, lsf=None,
                           refraction=Refraction(airmass=[1.3, 1.4, 1.5], parallactic_angle_deg=[-30.0, 0.0, 30.0],
                                                 tolerance_arcsec=0.002))
    peak = float(np.abs(fine.rss.flux.values).max())
    assert np.abs(a.rss.flux.values - fine.rss.flux.values).max() < 0.03 * peak
    velocity = open_cube(np.ones((3, 40, 40)), channel=[0.0, 1.0, 2.0], channel_units="km/s", pixel_scale_kpc=0.25)
    with pytest.raises(ValidationError, match="wavelength cube"):
        rifs_xr.observe(velocity, design="N19", redshift=Z, seeing=1.5, refraction=dar)


def test_fibres_drifting_off_the_cube_are_caught():
    from rifs_xr import IFUDesign
    from rifs_xr.errors import GeometryError

    cube, _ = _point_source_cube(n_channel=20, n=41, chunks=None)  # 10.25" across
    design = IFUDesign.from_positions([0.0, 4.9], [0.0, 0.0], core_diameter_arcsec=2.0)
    dar = Refraction(airmass=2.0, parallactic_angle_deg=90.0)  # blue light displaced east: fibres move west (+x)
    rifs_xr.observe_fibres(cube, design, redshift=Z, seeing=None)  # fits without refraction
    with pytest.raises(GeometryError, match="outside the cube"):
        rifs_xr.observe_fibres(cube, design, redshift=Z, seeing=None, refraction=dar)
    rss = rifs_xr.observe_fibres(cube, design, redshift=Z, seeing=None, refraction=dar, outside="mask")
    assert np.isnan(rss.flux.values[1]).all() and np.isfinite(rss.flux.values[0]).all()


def test_operator_blocks_keep_every_channel_within_the_tolerance():
    from rifs_xr import IFUDesign, Seeing
    from rifs_xr.conditions import exposure_operators

    cube, lam = _point_source_cube(n_channel=600, n=41, chunks=None)
    table = IFUDesign.manga("N19").fibres()
    dar = Refraction(airmass=[1.2, 1.5, 1.8], parallactic_angle_deg=[10.0, 50.0, 90.0], tolerance_arcsec=0.03)
    seeing = Seeing(fwhm_arcsec=1.5).resolved("wavelength")
    pixels = (np.zeros(57) + 20.0, np.zeros(57) + 20.0, np.ones(57))
    family, block_of = exposure_operators(cube, table, pixels, scale=0.25, method="exact", seeing=seeing,
                                          refraction=dar, conditions=None)
    dx, dy = dar.offsets_arcsec(lam, 3)
    # block shifts (pixels, fibre frame) against the exact per-channel image offsets (arcsec)
    err = np.hypot(-family.shift_x[:, block_of] * 0.25 - dx, -family.shift_y[:, block_of] * 0.25 - dy)
    assert err.max() <= 0.03 + 1e-12 and err.max() > 0.005
    fwhm = seeing.fwhm_at(lam)
    for b in range(family.n_block):  # and the seeing criterion of Seeing.channel_blocks
        f = fwhm[block_of == b]
        assert f.max() / f.min() <= 1.01 + 1e-12
    assert family.n_block < len(dar.channel_blocks(lam, 3)) + len(seeing.channel_blocks(lam))
