"""Tests for rifs_xr.placement.Placement."""

from __future__ import annotations

import math

import astropy.units as u
import numpy as np
import pytest
from astropy.cosmology import WMAP9, FlatLambdaCDM, Planck15

from rifs_xr.errors import GeometryError, RifsError, ValidationError
from rifs_xr.placement import DEFAULT_COSMOLOGY, Placement


def test_default_is_planck15_and_scale_matches_astropy():
    p = Placement(redshift=0.03)
    assert p.cosmology is Planck15 and DEFAULT_COSMOLOGY is Planck15
    expected = (Planck15.kpc_proper_per_arcmin(0.03) / 60).to_value(u.kpc / u.arcmin)
    assert p.kpc_per_arcsec == pytest.approx(expected, rel=1e-12)
    assert p.kpc_per_arcsec == pytest.approx(0.6206, abs=1e-4)
    assert isinstance(p.kpc_per_arcsec, float)


def test_other_cosmologies_accepted():
    custom = FlatLambdaCDM(H0=70.0, Om0=0.3)
    for cosmo in (custom, WMAP9):
        p = Placement(redshift=0.05, cosmology=cosmo)
        assert p.cosmology is cosmo
        expected = (cosmo.kpc_proper_per_arcmin(0.05) / 60).to_value(u.kpc / u.arcmin)
        assert p.kpc_per_arcsec == pytest.approx(expected, rel=1e-12)
    # a larger H0 makes the galaxy closer, so it looks bigger: fewer kpc per arcsec
    assert Placement(redshift=0.05, cosmology=FlatLambdaCDM(H0=80, Om0=0.3)).kpc_per_arcsec < Placement(
        redshift=0.05, cosmology=custom
    ).kpc_per_arcsec


def test_redshift_normalised_to_float():
    p = Placement(redshift=np.float32(0.1))
    assert type(p.redshift) is float and p.redshift == pytest.approx(0.1)


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        ({"redshift": 0.0}, r"redshift must be > 0, got 0\.0"),
        ({"redshift": -0.01}, r"redshift must be > 0"),
        ({"redshift": float("nan")}, r"redshift must be finite"),
        ({"redshift": float("inf")}, r"redshift must be finite"),
        ({"redshift": "high"}, r"redshift must be a real number"),
        ({"redshift": None}, r"redshift must be a real number"),
        ({"redshift": True}, r"redshift must be a number"),
        ({"redshift": 25.0}, r"redshift must be <= 20"),
        ({"redshift": 0.03, "cosmology": "Planck15"}, r"cosmology must be an astropy Cosmology.*got str"),
        ({"redshift": 0.03, "cosmology": 67.74}, r"cosmology must be an astropy Cosmology.*got float"),
    ],
)
def test_invalid_placement_rejected(kwargs, pattern):
    with pytest.raises(ValidationError, match=pattern) as info:
        Placement(**kwargs)
    assert isinstance(info.value, RifsError)


def test_keyword_only_and_frozen():
    with pytest.raises(TypeError):
        Placement(0.03)  # type: ignore[misc]
    p = Placement(redshift=0.03)
    with pytest.raises(AttributeError):
        p.redshift = 0.1  # type: ignore[misc]
    assert p == Placement(redshift=0.03) and p != Placement(redshift=0.04)
    assert p != Placement(redshift=0.03, cosmology=WMAP9)
    assert hash(p) == hash(Placement(redshift=0.03))  # usable as a dict key


def test_arcsec_per_pixel():
    p = Placement(redshift=0.03)
    assert p.arcsec_per_pixel(0.2) == pytest.approx(0.2 / p.kpc_per_arcsec)
    for bad in (0.0, -0.2, float("nan")):
        with pytest.raises(ValidationError, match="pixel_scale_kpc"):
            p.arcsec_per_pixel(bad)


def test_check_cube_size():
    p = Placement(redshift=0.03)
    pixel = p.arcsec_per_pixel(0.2)  # ~0.32 arcsec
    n_just_fits = math.ceil(2.0 / pixel)
    p.check_cube_size(n_just_fits, 0.2, 2.0)  # no error
    p.check_cube_size(150, 0.2, 2.0)
    with pytest.raises(GeometryError, match=r"cube spans .* arcsec, smaller than one fibre core \(2\.0 arcsec\)"):
        p.check_cube_size(n_just_fits - 1, 0.2, 2.0)
    # the same cube far away is too small
    with pytest.raises(GeometryError, match="at redshift 1.0"):
        Placement(redshift=1.0).check_cube_size(10, 0.2, 2.0)
    assert issubclass(GeometryError, ValidationError)


@pytest.mark.parametrize(
    "args, pattern",
    [((0, 0.2, 2.0), "n_pixels"), ((10.5, 0.2, 2.0), "n_pixels"), ((10, 0.0, 2.0), "pixel_scale_kpc"), ((10, 0.2, -2.0), "core_diameter_arcsec")],
)
def test_check_cube_size_bad_arguments(args, pattern):
    with pytest.raises(ValidationError, match=pattern):
        Placement(redshift=0.03).check_cube_size(*args)


def test_to_attrs():
    p = Placement(redshift=0.03)
    attrs = p.to_attrs()
    assert attrs["redshift"] == 0.03
    assert attrs["cosmology"] == "Planck15"
    assert attrs["cosmology_H0"] == pytest.approx(67.74) and attrs["cosmology_Om0"] == pytest.approx(0.3075)
    assert attrs["kpc_per_arcsec"] == pytest.approx(p.kpc_per_arcsec)
    assert attrs["luminosity_distance_mpc"] == pytest.approx(Planck15.luminosity_distance(0.03).to_value(u.Mpc))
    assert attrs["luminosity_distance_mpc"] == pytest.approx(135.8, abs=0.1)
    # all values are plain scalars or strings, so they can be written to netCDF/Zarr attrs
    assert all(isinstance(v, (float, str)) for v in attrs.values())
    custom = Placement(redshift=0.1, cosmology=FlatLambdaCDM(H0=70.0, Om0=0.3)).to_attrs()
    assert custom["cosmology"] == "FlatLambdaCDM" and custom["cosmology_H0"] == 70.0
    assert custom["cosmology_repr"].startswith("FlatLambdaCDM(H0=70.0 km / (Mpc s), Om0=0.3")
