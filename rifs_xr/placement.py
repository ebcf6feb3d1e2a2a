"""Placement: a redshift and a cosmology give the angular scale of the cube.

The default cosmology is the paper's Planck 2015 (astropy's ``Planck15``:
H0 = 67.74, Om0 = 0.3075); any :class:`astropy.cosmology.Cosmology` is accepted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import astropy.units as u
from astropy.cosmology import Cosmology, Planck15

from ._validate import finite_number, positive, positive_int
from .errors import GeometryError, ValidationError

__all__ = ["Placement", "DEFAULT_COSMOLOGY"]

#: The cosmology of Bottrell & Hani (2022): Planck 2015.
DEFAULT_COSMOLOGY: Cosmology = Planck15


@dataclass(frozen=True, kw_only=True)
class Placement:
    """A cube placed at a redshift in a cosmology.

    Parameters
    ----------
    redshift : float
        Source redshift, ``0 < z <= 20``.
    cosmology : astropy.cosmology.Cosmology, optional
        Any astropy FLRW cosmology (default Planck 2015).

    Raises
    ------
    ValidationError
        If the redshift is not a finite number in ``(0, 20]`` or the
        cosmology is not an astropy cosmology with distances.

    Examples
    --------
    >>> p = Placement(redshift=0.03)
    >>> round(p.kpc_per_arcsec, 4), round(p.arcsec_per_pixel(0.2), 4)
    (0.6206, 0.3223)
    """

    redshift: float
    # astropy cosmologies are not hashable: compare them, but hash the redshift only
    cosmology: Cosmology | None = field(default=None, hash=False)

    def __post_init__(self) -> None:
        if isinstance(self.redshift, bool):
            raise ValidationError(f"redshift must be a number, got {self.redshift!r}")
        z = finite_number("redshift", self.redshift)
        if z <= 0:
            raise ValidationError(
                f"redshift must be > 0, got {self.redshift!r}; a cube at z <= 0 has no angular size"
            )
        if z > 20:
            raise ValidationError(f"redshift must be <= 20, got {self.redshift!r}")
        object.__setattr__(self, "redshift", z)
        cosmo = self.cosmology if self.cosmology is not None else DEFAULT_COSMOLOGY
        if not isinstance(cosmo, Cosmology):
            raise ValidationError(
                f"cosmology must be an astropy Cosmology (e.g. astropy.cosmology.Planck18), got"
                f" {type(cosmo).__name__}"
            )
        if not all(hasattr(cosmo, name) for name in ("kpc_proper_per_arcmin", "luminosity_distance", "H0", "Om0")):
            raise ValidationError(
                f"cosmology {type(cosmo).__name__} has no distances (kpc_proper_per_arcmin, luminosity_distance);"
                " use an FLRW cosmology such as astropy.cosmology.FlatLambdaCDM"
            )
        object.__setattr__(self, "cosmology", cosmo)

    @property
    def kpc_per_arcsec(self) -> float:
        """Proper transverse scale at the redshift, in kpc per arcsec."""
        return float(self.cosmology.kpc_proper_per_arcmin(self.redshift).to_value(u.kpc / u.arcsec))

    @property
    def luminosity_distance_mpc(self) -> float:
        """Luminosity distance, in Mpc."""
        return float(self.cosmology.luminosity_distance(self.redshift).to_value(u.Mpc))

    def arcsec_per_pixel(self, pixel_scale_kpc: float) -> float:
        """Angular size of a pixel of ``pixel_scale_kpc`` kpc, in arcsec."""
        return positive("pixel_scale_kpc", pixel_scale_kpc, unit="kpc") / self.kpc_per_arcsec

    def check_cube_size(self, n_pixels: int, pixel_scale_kpc: float, core_diameter_arcsec: float) -> None:
        """Raise :class:`GeometryError` if the cube is smaller than one fibre core on the sky.

        Parameters
        ----------
        n_pixels : int
            Pixels along the cube's larger side.
        pixel_scale_kpc : float
            Physical pixel size, kpc.
        core_diameter_arcsec : float
            Fibre core diameter, arcsec.

        Raises
        ------
        GeometryError
            If ``n_pixels`` pixels span less than one core diameter.
        ValidationError
            If an argument is not positive.
        """
        n = positive_int("n_pixels", n_pixels)
        core = positive("core_diameter_arcsec", core_diameter_arcsec, unit="arcsec")
        size = n * self.arcsec_per_pixel(pixel_scale_kpc)
        if size < core:
            raise GeometryError(
                f"at redshift {self.redshift} the cube spans {size:.3g} arcsec, smaller than one fibre core"
                f" ({core_diameter_arcsec} arcsec); choose a lower redshift or a larger cube"
            )

    def to_attrs(self) -> dict[str, Any]:
        """Provenance attributes: redshift, cosmology (name, H0, Om0, full description), scales."""
        cosmo = self.cosmology
        return {
            "redshift": self.redshift,
            "cosmology": str(getattr(cosmo, "name", None) or type(cosmo).__name__),
            "cosmology_H0": float(cosmo.H0.to_value(u.km / u.s / u.Mpc)),
            "cosmology_Om0": float(cosmo.Om0),
            "kpc_per_arcsec": self.kpc_per_arcsec,
            "luminosity_distance_mpc": self.luminosity_distance_mpc,
            "cosmology_repr": str(cosmo),
        }
