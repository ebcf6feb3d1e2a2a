"""Point-spread-function kernels integrated over square pixels (numpy/scipy only).

All kernels are returned as odd-sized square ``float64`` arrays of side
``2 n + 1`` whose central pixel ``(n, n)`` is centred on the PSF centre, so a
``same``-mode convolution does not shift the image.  Every kernel is
normalised to sum to 1.

Conventions
-----------
Lengths are in **pixels** of the target grid unless an argument name says
otherwise (``*_arcsec``).  Kernel pixel ``(n + di, n + dj)`` covers the
offsets ``[dj - 1/2, dj + 1/2) x [di - 1/2, di + 1/2)`` from the PSF centre
(rows ``i`` along y, columns ``j`` along x, as for cubes ``(channel, y, x)``).

Pixel integration
-----------------
Values are the PSF *integrated over each pixel*, not sampled at the pixel
centre (the two differ by several per cent when the FWHM is ~2 pixels):

* Gaussian: exact, the outer product of 1-D ``erf`` differences.
* MaNGA double Gaussian: exact, the weighted sum of two such products.
* Moffat: tensor-product Gauss-Legendre quadrature, ``quadrature_order``
  nodes per axis per pixel (default 8).  Pixels are split into ``s x s``
  sub-pixels, ``s = min(8, ceil(1 / fwhm_pixels))``, so the PSF spans at
  least one sub-pixel.  The relative error per pixel is below ~5e-7 for
  FWHM >= 1 pixel and beta in [1.2, 5] (checked against adaptive
  ``scipy.integrate.dblquad``) and decreases quickly with the FWHM.
* User image: flux-conserving resampling (:func:`resample_kernel_image`).

Truncation
----------
A kernel is truncated where the radial profile ``k(r)`` falls to
``truncate_fraction`` times its peak ``k(0)`` (default ``1e-4``).  With
``r_t`` that radius (:func:`truncation_radius`), the half-width is the
smallest ``n`` whose footprint contains the disc of radius ``r_t``:
``n = max(0, ceil(r_t - 1/2))`` (:func:`half_width`).  Every point outside
the footprint is then at a radius ``>= n + 1/2 >= r_t`` where the profile is
``<= truncate_fraction * k(0)``.  The kernel is renormalised to sum 1 after
truncation.  The flux outside ``r_t`` is ``f`` for a Gaussian, about
``40 f / 13`` for the double Gaussian (its wide component dominates there),
and ``f ** ((beta - 1) / beta)`` for a Moffat profile: heavy-winged
Moffat profiles (beta close to 1) lose noticeably more flux at a given
fraction, so lower ``truncate_fraction`` for them.
"""

from __future__ import annotations

import math
import numpy as np
from scipy import optimize, special

from .._validate import finite_number, one_of, positive, positive_int
from ..errors import ValidationError

__all__ = [
    "FWHM_TO_SIGMA",
    "MANGA_WEIGHTS",
    "MANGA_SIGMA_FACTOR",
    "DEFAULT_TRUNCATE_FRACTION",
    "DEFAULT_MOFFAT_BETA",
    "MAX_HALF_WIDTH",
    "PROFILE_MODELS",
    "manga_sigmas",
    "moffat_alpha",
    "radial_profile",
    "truncation_radius",
    "half_width",
    "gaussian_kernel",
    "double_gaussian_kernel",
    "moffat_kernel",
    "resample_kernel_image",
    "trim_kernel",
]

#: sigma = FWHM * FWHM_TO_SIGMA for a Gaussian, i.e. 1 / (2 sqrt(2 ln 2)).
FWHM_TO_SIGMA: float = 1.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))

#: Weights of the narrow and the wide component of the MaNGA double Gaussian.
MANGA_WEIGHTS: tuple[float, float] = (9.0 / 13.0, 4.0 / 13.0)

#: sigma1 = FWHM / (MANGA_SIGMA_FACTOR * 2 sqrt(2 ln 2)), sigma2 = 2 sigma1.
MANGA_SIGMA_FACTOR: float = 1.05

#: Default truncation: the kernel stops where the profile is 1e-4 of its peak.
DEFAULT_TRUNCATE_FRACTION: float = 1e-4

#: Default Moffat index (Trujillo et al. 2001, atmospheric turbulence theory).
DEFAULT_MOFFAT_BETA: float = 4.765

#: Largest kernel half-width (pixels) built before refusing: 2 * 2048 + 1 pixels a side.
MAX_HALF_WIDTH: int = 2048

#: Models understood by :func:`radial_profile` and :func:`truncation_radius`.
PROFILE_MODELS: tuple[str, ...] = ("gaussian", "manga", "moffat")

_MAX_SUBPIXELS = 8


# --------------------------------------------------------------------------- helpers
def manga_sigmas(fwhm_pixels: float) -> tuple[float, float]:
    """Return the two Gaussian widths of the MaNGA double-Gaussian PSF.

    Parameters
    ----------
    fwhm_pixels : float
        Seeing FWHM (any length unit; the result is in the same unit).

    Returns
    -------
    sigma1, sigma2 : float
        ``sigma1 = FWHM / (1.05 * 2 sqrt(2 ln 2))`` and ``sigma2 = 2 sigma1``
        (Bottrell & Hani 2022, eq. 9-11).

    Examples
    --------
    >>> s1, s2 = manga_sigmas(2.0)
    >>> round(s1, 6), s2 == 2 * s1
    (0.808878, True)
    """
    fwhm = positive("fwhm_pixels", fwhm_pixels)
    s1 = fwhm * FWHM_TO_SIGMA / MANGA_SIGMA_FACTOR
    return s1, 2.0 * s1


def moffat_alpha(fwhm_pixels: float, beta: float) -> float:
    """Return the Moffat core width ``alpha`` from the FWHM and ``beta``.

    Parameters
    ----------
    fwhm_pixels : float
        FWHM (any length unit; ``alpha`` is in the same unit).
    beta : float
        Moffat index, > 1.

    Returns
    -------
    float
        ``alpha = FWHM / (2 sqrt(2 ** (1 / beta) - 1))``.

    Examples
    --------
    >>> round(moffat_alpha(1.0, 1.0 + 1e-12), 6)  # beta -> 1: alpha -> FWHM / 2
    0.5
    """
    fwhm = positive("fwhm_pixels", fwhm_pixels)
    b = _check_beta(beta)
    return fwhm / (2.0 * math.sqrt(2.0 ** (1.0 / b) - 1.0))


def _check_beta(beta: float) -> float:
    b = finite_number("beta", beta)
    if b <= 1.0:
        raise ValidationError(
            f"beta must be > 1 for a Moffat profile (its flux diverges otherwise), got {beta!r}; "
            f"typical seeing has beta ~ 2.5-5 (default {DEFAULT_MOFFAT_BETA})"
        )
    return b


def _check_fraction(truncate_fraction: float) -> float:
    f = finite_number("truncate_fraction", truncate_fraction)
    if not 0.0 < f < 1.0:
        raise ValidationError(
            f"truncate_fraction must be in (0, 1) (fraction of the PSF peak where the kernel stops), "
            f"got {truncate_fraction!r}; the default is {DEFAULT_TRUNCATE_FRACTION}"
        )
    return f


def _check_half_width(n: int, what: str) -> int:
    if n > MAX_HALF_WIDTH:
        raise ValidationError(
            f"{what} would need a kernel of {2 * n + 1} x {2 * n + 1} pixels "
            f"(half-width {n} > {MAX_HALF_WIDTH}); use a coarser pixel scale or a larger "
            f"truncate_fraction"
        )
    return n


# --------------------------------------------------------------------------- profiles
def radial_profile(
    r: float | np.ndarray,
    model: str,
    fwhm_pixels: float,
    *,
    beta: float | None = None,
) -> float | np.ndarray:
    """Evaluate a circular PSF profile, normalised to unit integral over the plane.

    Parameters
    ----------
    r : float or array_like
        Radius from the PSF centre, in pixels (>= 0).
    model : {"gaussian", "manga", "moffat"}
        Gaussian (``sigma = FWHM / (2 sqrt(2 ln 2))``), MaNGA double Gaussian
        ``9/13 G(sigma1) + 4/13 G(2 sigma1)``, or Moffat
        ``(beta - 1) / (pi alpha^2) (1 + r^2 / alpha^2) ** -beta``.
    fwhm_pixels : float
        FWHM in pixels (> 0).  For ``"manga"`` this is the nominal seeing FWHM
        that defines ``sigma1`` (the FWHM of the sum is slightly different).
    beta : float, optional
        Moffat index (> 1); default :data:`DEFAULT_MOFFAT_BETA`.  Ignored by the
        Gaussian models.

    Returns
    -------
    float or numpy.ndarray
        Surface density per pixel**2 (integrates to 1 over the plane).

    Examples
    --------
    >>> import numpy as np
    >>> p = radial_profile(np.array([0.0, 1.0]), "gaussian", 2 * np.sqrt(2 * np.log(2)))
    >>> bool(np.isclose(p[1] / p[0], np.exp(-0.5)))
    True
    """
    model = one_of("model", model, PROFILE_MODELS)
    fwhm = positive("fwhm_pixels", fwhm_pixels)
    rr = np.asarray(r, dtype=float)
    r2 = rr * rr
    if model == "gaussian":
        out = _gauss2d(r2, fwhm * FWHM_TO_SIGMA)
    elif model == "manga":
        s1, s2 = manga_sigmas(fwhm)
        out = MANGA_WEIGHTS[0] * _gauss2d(r2, s1) + MANGA_WEIGHTS[1] * _gauss2d(r2, s2)
    else:
        b = DEFAULT_MOFFAT_BETA if beta is None else _check_beta(beta)
        out = _moffat2d(r2, moffat_alpha(fwhm, b), b)
    return out if out.ndim else float(out)


def _gauss2d(r2: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * r2 / (sigma * sigma)) / (2.0 * math.pi * sigma * sigma)


def _moffat2d(r2: np.ndarray, alpha: float, beta: float) -> np.ndarray:
    a2 = alpha * alpha
    return (beta - 1.0) / (math.pi * a2) * (1.0 + r2 / a2) ** (-beta)


def truncation_radius(
    model: str,
    fwhm_pixels: float,
    truncate_fraction: float = DEFAULT_TRUNCATE_FRACTION,
    *,
    beta: float | None = None,
) -> float:
    """Radius where a PSF profile falls to ``truncate_fraction`` of its peak.

    Parameters
    ----------
    model : {"gaussian", "manga", "moffat"}
        Profile, as in :func:`radial_profile`.
    fwhm_pixels : float
        FWHM in pixels (> 0).
    truncate_fraction : float, optional
        Fraction of the peak, in (0, 1).  Default ``1e-4``.
    beta : float, optional
        Moffat index (> 1); default :data:`DEFAULT_MOFFAT_BETA`.

    Returns
    -------
    float
        ``r_t`` in pixels with ``k(r_t) = truncate_fraction * k(0)``: analytic
        for the Gaussian (``sigma sqrt(-2 ln f)``) and Moffat
        (``alpha sqrt(f ** (-1/beta) - 1)``), root-found for the double Gaussian.

    Examples
    --------
    >>> import math
    >>> r = truncation_radius("gaussian", 1.0, 1e-4)
    >>> math.isclose(r, math.sqrt(-2 * math.log(1e-4)) / (2 * math.sqrt(2 * math.log(2))))
    True
    """
    model = one_of("model", model, PROFILE_MODELS)
    fwhm = positive("fwhm_pixels", fwhm_pixels)
    f = _check_fraction(truncate_fraction)
    if model == "gaussian":
        return fwhm * FWHM_TO_SIGMA * math.sqrt(-2.0 * math.log(f))
    if model == "moffat":
        b = DEFAULT_MOFFAT_BETA if beta is None else _check_beta(beta)
        return moffat_alpha(fwhm, b) * math.sqrt(f ** (-1.0 / b) - 1.0)
    # MaNGA: k(r) / k(0) = (9 exp(-r^2 / 2 s1^2) + exp(-r^2 / 8 s1^2)) / 10.
    s1, s2 = manga_sigmas(fwhm)

    def ratio(x: float) -> float:
        return (9.0 * math.exp(-0.5 * (x / s1) ** 2) + math.exp(-0.5 * (x / s2) ** 2)) / 10.0 - f

    # Bracket: the wide component alone reaches 10 f at s2 sqrt(-2 ln(10 f)) (if 10 f < 1)
    # and the sum is below 10/10 * wide term, so the root is below s2 sqrt(-2 ln f).
    hi = s2 * math.sqrt(-2.0 * math.log(f))
    return float(optimize.brentq(ratio, 0.0, hi, xtol=1e-12 * hi, rtol=1e-14))


def half_width(radius_pixels: float) -> int:
    """Smallest kernel half-width ``n`` whose footprint contains a disc of ``radius_pixels``.

    The footprint of a ``(2n + 1)``-pixel kernel spans ``[-n - 1/2, n + 1/2]``
    pixels on each axis, so ``n = max(0, ceil(radius_pixels - 1/2))``.

    Parameters
    ----------
    radius_pixels : float
        Radius in pixels (>= 0).

    Returns
    -------
    int

    Examples
    --------
    >>> half_width(0.4), half_width(0.5), half_width(0.51), half_width(3.2)
    (0, 0, 1, 3)
    """
    r = finite_number("radius_pixels", radius_pixels)
    if r < 0:
        raise ValidationError(f"radius_pixels must be >= 0, got {radius_pixels!r}")
    return max(0, int(math.ceil(r - 0.5)))


# --------------------------------------------------------------------------- kernels
def _gauss_pixel_1d(sigma: float, n: int) -> np.ndarray:
    """Exact 1-D integral of a unit Gaussian over pixels -n..n, exactly symmetric."""
    k = np.arange(n + 1, dtype=float)
    s = sigma * math.sqrt(2.0)
    half = np.empty(n + 1)
    half[0] = special.erf(0.5 / s)
    # erfc differences keep full relative precision in the far wings.
    half[1:] = 0.5 * (special.erfc((k[1:] - 0.5) / s) - special.erfc((k[1:] + 0.5) / s))
    return np.concatenate([half[:0:-1], half])


def gaussian_kernel(
    sigma_pixels: float,
    *,
    truncate_fraction: float = DEFAULT_TRUNCATE_FRACTION,
) -> np.ndarray:
    """Circular Gaussian kernel integrated exactly over square pixels.

    Parameters
    ----------
    sigma_pixels : float
        Gaussian standard deviation in pixels (> 0);
        ``sigma = FWHM / (2 sqrt(2 ln 2))``.
    truncate_fraction : float, optional
        The kernel stops where the profile falls below this fraction of its
        peak (see the module notes).  Default ``1e-4``.

    Returns
    -------
    numpy.ndarray
        ``(2n + 1, 2n + 1)`` array summing to 1, exactly symmetric under
        flips and transposition: the outer product of 1-D ``erf`` differences.

    Examples
    --------
    >>> k = gaussian_kernel(1.0)
    >>> k.shape, bool(abs(k.sum() - 1) < 1e-12), bool((k == k.T).all())
    ((9, 9), True, True)
    """
    sigma = positive("sigma_pixels", sigma_pixels)
    f = _check_fraction(truncate_fraction)
    n = _check_half_width(
        half_width(sigma * math.sqrt(-2.0 * math.log(f))), f"a Gaussian of sigma {sigma} pixels"
    )
    p = _gauss_pixel_1d(sigma, n)
    p = p / p.sum()
    return np.outer(p, p)


def double_gaussian_kernel(
    fwhm_pixels: float,
    *,
    truncate_fraction: float = DEFAULT_TRUNCATE_FRACTION,
) -> np.ndarray:
    """MaNGA double-Gaussian seeing kernel integrated exactly over square pixels.

    ``k(r) = 9/13 G(r, sigma1) + 4/13 G(r, sigma2)`` with
    ``sigma1 = FWHM / (1.05 * 2 sqrt(2 ln 2))`` and ``sigma2 = 2 sigma1``
    (Bottrell & Hani 2022, eq. 9-11).

    Parameters
    ----------
    fwhm_pixels : float
        Seeing FWHM in pixels (> 0).
    truncate_fraction : float, optional
        The kernel stops where the profile falls below this fraction of its
        peak.  Default ``1e-4``.

    Returns
    -------
    numpy.ndarray
        ``(2n + 1, 2n + 1)`` array summing to 1, exactly symmetric.  Before
        renormalisation each pixel is ``9/13 P1 + 4/13 P2`` with ``P1, P2`` the
        exact pixel integrals of the unit Gaussians.

    Examples
    --------
    >>> k = double_gaussian_kernel(3.0)
    >>> k.shape[0] % 2, bool(abs(k.sum() - 1) < 1e-12), bool((k == k[::-1, ::-1]).all())
    (1, True, True)
    """
    fwhm = positive("fwhm_pixels", fwhm_pixels)
    f = _check_fraction(truncate_fraction)
    s1, s2 = manga_sigmas(fwhm)
    n = _check_half_width(
        half_width(truncation_radius("manga", fwhm, f)), f"a double Gaussian of FWHM {fwhm} pixels"
    )
    p1 = _gauss_pixel_1d(s1, n)
    p2 = _gauss_pixel_1d(s2, n)
    k = MANGA_WEIGHTS[0] * np.outer(p1, p1) + MANGA_WEIGHTS[1] * np.outer(p2, p2)
    return k / k.sum()


def moffat_kernel(
    fwhm_pixels: float,
    beta: float = DEFAULT_MOFFAT_BETA,
    *,
    truncate_fraction: float = DEFAULT_TRUNCATE_FRACTION,
    quadrature_order: int = 8,
) -> np.ndarray:
    """Circular Moffat kernel integrated over square pixels by Gauss-Legendre quadrature.

    ``k(r) = (beta - 1) / (pi alpha^2) (1 + r^2 / alpha^2) ** -beta`` with
    ``FWHM = 2 alpha sqrt(2 ** (1 / beta) - 1)``.

    Parameters
    ----------
    fwhm_pixels : float
        FWHM in pixels (> 0).
    beta : float, optional
        Moffat index (> 1).  Default 4.765 (Trujillo et al. 2001).
    truncate_fraction : float, optional
        The kernel stops where the profile falls below this fraction of its
        peak.  Default ``1e-4``.  The flux beyond the truncation radius is
        ``truncate_fraction ** ((beta - 1) / beta)`` before renormalisation.
    quadrature_order : int, optional
        Gauss-Legendre nodes per axis per (sub-)pixel.  Default 8: relative
        error per pixel below ~5e-7 for FWHM >= 1 pixel (module notes).

    Returns
    -------
    numpy.ndarray
        ``(2n + 1, 2n + 1)`` array summing to 1, exactly symmetric under
        flips and transposition.

    Examples
    --------
    >>> k = moffat_kernel(2.0, 3.0)
    >>> bool(abs(k.sum() - 1) < 1e-12), bool((k == k.T).all()), bool((k == k[:, ::-1]).all())
    (True, True, True)
    """
    fwhm = positive("fwhm_pixels", fwhm_pixels)
    b = _check_beta(beta)
    f = _check_fraction(truncate_fraction)
    m = positive_int("quadrature_order", quadrature_order)
    alpha = moffat_alpha(fwhm, b)
    n = _check_half_width(
        half_width(alpha * math.sqrt(f ** (-1.0 / b) - 1.0)),
        f"a Moffat profile of FWHM {fwhm} pixels and beta {b}",
    )
    # Composite Gauss-Legendre nodes on [-1/2, 1/2]: s sub-intervals of m nodes each.
    s = min(_MAX_SUBPIXELS, max(1, math.ceil(1.0 / fwhm)))
    x, w = np.polynomial.legendre.leggauss(m)
    centres = (np.arange(s) + 0.5) / s - 0.5
    nodes = (centres[:, None] + x[None, :] / (2.0 * s)).ravel()
    weights = np.tile(w / (2.0 * s), s)
    # Quadrant of offsets 0..n (mirrored afterwards so flips are exact).
    k = np.arange(n + 1, dtype=float)
    u2 = (k[:, None] + nodes[None, :]) ** 2  # (n + 1, M): squared offsets of every node
    a2 = alpha * alpha
    quad = np.zeros((n + 1, n + 1))
    # Loop over quadrature nodes only; every pass is vectorised over all pixels.
    for p in range(nodes.size):
        for q in range(nodes.size):
            quad += (weights[p] * weights[q]) * (1.0 + (u2[:, p, None] + u2[None, :, q]) / a2) ** (-b)
    quad = 0.5 * (quad + quad.T)  # exact transpose symmetry
    full = np.concatenate([quad[:0:-1], quad], axis=0)
    full = np.concatenate([full[:, :0:-1], full], axis=1)
    return full / full.sum()


def _linear_interp_matrix(x: np.ndarray, n_nodes: int) -> np.ndarray:
    """Matrix L with ``L @ c`` = piecewise-linear interpolation of ``c`` (nodes 0..n_nodes-1)
    at positions ``x`` (node units), constant beyond the ends."""
    xc = np.clip(x, 0.0, n_nodes - 1.0)  # n_nodes >= 2 (pixel corners)
    i0 = np.minimum(np.floor(xc).astype(np.intp), n_nodes - 2)
    t = xc - i0
    mat = np.zeros((x.size, n_nodes))
    rows = np.arange(x.size)
    mat[rows, i0] = 1.0 - t
    mat[rows, i0 + 1] += t
    return mat


def resample_kernel_image(
    image: np.ndarray,
    image_pixel_arcsec: float,
    target_pixel_arcsec: float,
    *,
    centre: str = "centroid",
) -> np.ndarray:
    """Resample a PSF image onto a pixel grid of another scale, conserving flux.

    The image is taken as piecewise constant over its pixels.  Its 2-D
    cumulative sum (flux enclosed below and left of every pixel corner) is
    bilinear between corners, so interpolating it bilinearly at the target
    pixel edges and differencing gives the exact flux of the piecewise-
    constant image in every target pixel.  The result is re-centred,
    covers the whole input image, and is renormalised to sum 1.

    Parameters
    ----------
    image : array_like
        2-D PSF image, finite, non-negative, with a positive sum.
    image_pixel_arcsec : float
        Pixel scale of ``image`` in arcsec (> 0).
    target_pixel_arcsec : float
        Pixel scale of the output kernel in arcsec (> 0).
    centre : {"centroid", "geometric"}, optional
        Which point of the input lands on the centre of the output's central
        pixel: the flux-weighted centroid (default; the kernel then does not
        shift the image it convolves) or the geometric centre of the image
        array.  For an odd-sized image symmetric about its central pixel both
        are the same.

    Returns
    -------
    numpy.ndarray
        ``(2n + 1, 2n + 1)`` kernel summing to 1, the smallest odd square of
        target pixels that contains the whole input image.  An odd-sized,
        centred image resampled onto its own pixel scale comes back unchanged
        (up to rounding and renormalisation).

    Examples
    --------
    >>> import numpy as np
    >>> img = np.zeros((3, 3)); img[1, 1] = 4.0
    >>> resample_kernel_image(img, 0.5, 0.5)[1, 1]
    np.float64(1.0)
    >>> resample_kernel_image(np.ones((4, 4)), 0.25, 0.5)  # 1 arcsec square -> 3 x 3 of 0.5"
    array([[0.0625, 0.125 , 0.0625],
           [0.125 , 0.25  , 0.125 ],
           [0.0625, 0.125 , 0.0625]])
    """
    img = _check_kernel_image(image, "image")
    s_in = positive("image_pixel_arcsec", image_pixel_arcsec, unit="arcsec")
    s_out = positive("target_pixel_arcsec", target_pixel_arcsec, unit="arcsec")
    centre = one_of("centre", centre, ("centroid", "geometric"))
    ny, nx = img.shape
    total = img.sum()
    if centre == "centroid":
        cy = float((img.sum(axis=1) @ (np.arange(ny) + 0.5)) / total)
        cx = float((img.sum(axis=0) @ (np.arange(nx) + 0.5)) / total)
    else:
        cy, cx = ny / 2.0, nx / 2.0
    ratio = s_out / s_in  # target pixel in input-pixel units
    extent = max(cx, nx - cx, cy, ny - cy) / ratio  # in target pixels
    n = _check_half_width(
        half_width(extent),
        f"an image of {ny} x {nx} pixels of {s_in} arcsec at {s_out} arcsec per pixel",
    )
    edges = np.arange(-n, n + 2, dtype=float) - 0.5  # target edges, target-pixel units
    cum = np.zeros((ny + 1, nx + 1))
    cum[1:, 1:] = np.cumsum(np.cumsum(img / total, axis=0), axis=1)
    ly = _linear_interp_matrix(edges * ratio + cy, ny + 1)
    lx = _linear_interp_matrix(edges * ratio + cx, nx + 1)
    c_new = ly @ cum @ lx.T
    out = np.diff(np.diff(c_new, axis=0), axis=1)
    out = np.clip(out, 0.0, None)  # remove -0 / rounding negatives from differencing
    return out / out.sum()


def trim_kernel(kernel: np.ndarray, truncate_fraction: float = DEFAULT_TRUNCATE_FRACTION) -> np.ndarray:
    """Crop an odd-sized square kernel to the pixels at or above a fraction of its peak.

    The result is the central ``(2m + 1) x (2m + 1)`` part, with ``m`` the
    smallest half-width such that every pixel outside it is below
    ``truncate_fraction * kernel.max()``; it is renormalised to sum 1.  Used
    for user-supplied kernel images, whose profile is known only through
    their pixel values.

    Parameters
    ----------
    kernel : array_like
        Odd-sized square kernel, finite and non-negative with a positive sum.
    truncate_fraction : float, optional
        Fraction of the peak pixel, in (0, 1).  Default ``1e-4``.

    Returns
    -------
    numpy.ndarray

    Examples
    --------
    >>> import numpy as np
    >>> k = np.full((5, 5), 1e-6); k[1:4, 1:4] = 1.0
    >>> trim_kernel(k, 1e-4).shape
    (3, 3)
    """
    k = _check_kernel_image(kernel, "kernel")
    f = _check_fraction(truncate_fraction)
    size = k.shape[0]
    if k.shape[1] != size or size % 2 == 0:
        raise ValidationError(
            f"kernel must be an odd-sized square array centred on its central pixel, got shape "
            f"{k.shape}; resample it first with resample_kernel_image"
        )
    n = size // 2
    off = np.abs(np.arange(size) - n)
    dist = np.maximum(off[:, None], off[None, :])  # Chebyshev distance from the centre
    m = int(dist[k >= f * k.max()].max())
    out = k[n - m : n + m + 1, n - m : n + m + 1]
    return out / out.sum()


def _check_kernel_image(image: object, name: str) -> np.ndarray:
    """Validate a user PSF image: 2-D, finite, non-negative, positive sum."""
    if image is None:
        raise ValidationError(f"{name} is required: pass a 2-D array holding the PSF image")
    try:
        arr = np.array(image, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError(
            f"{name} must be a 2-D numeric array, got {type(image).__name__}"
        ) from None
    if arr.ndim != 2 or 0 in arr.shape:
        raise ValidationError(
            f"{name} must be a non-empty 2-D array (y, x), got shape {arr.shape}; "
            "pass one PSF image, not a stack"
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValidationError(
            f"{name} must be finite; {int(bad.sum())} of {arr.size} values are NaN or inf: "
            "replace them (e.g. by 0) before building the kernel"
        )
    if (arr < 0).any():
        raise ValidationError(
            f"{name} must be non-negative; {int((arr < 0).sum())} values are negative "
            f"(minimum {arr.min()!r}): subtract the background more gently or clip at 0"
        )
    if not arr.sum() > 0:
        raise ValidationError(f"{name} must have a positive sum, got an image that sums to {arr.sum()!r}")
    return arr

