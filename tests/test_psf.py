"""Tests of the PSF kernels (rifs_xr.kernels.psf) and the Seeing configuration (rifs_xr.seeing)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, special

from rifs_xr.errors import RifsError, ValidationError
from rifs_xr.kernels import psf
from rifs_xr.seeing import Seeing, as_seeing

SIG = 1.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))  # sigma per unit FWHM, written out again here


# --------------------------------------------------------------------------- helpers (independent)
def gauss2d(x, y, sigma):
    return np.exp(-(x * x + y * y) / (2 * sigma * sigma)) / (2 * np.pi * sigma * sigma)


def manga2d(x, y, fwhm):
    s1 = fwhm / (1.05 * 2 * math.sqrt(2 * math.log(2)))
    return 9 / 13 * gauss2d(x, y, s1) + 4 / 13 * gauss2d(x, y, 2 * s1)


def moffat2d(x, y, fwhm, beta):
    alpha = fwhm / (2 * math.sqrt(2 ** (1 / beta) - 1))
    return (beta - 1) / (np.pi * alpha**2) * (1 + (x * x + y * y) / alpha**2) ** (-beta)


def pixel_integral(func, di, dj):
    """dblquad of func(x, y) over the pixel at offset (row di, column dj) from the centre."""
    val, _ = integrate.dblquad(
        lambda y, x: func(x, y), dj - 0.5, dj + 0.5, di - 0.5, di + 0.5, epsabs=1e-15, epsrel=1e-12
    )
    return val


def measured_fwhm(kernel):
    """FWHM (pixels) from the central row, by linear interpolation at half maximum."""
    n = kernel.shape[0] // 2
    row = kernel[n, n:]
    half = row[0] / 2
    j = int(np.argmax(row < half))
    hwhm = (j - 1) + (row[j - 1] - half) / (row[j - 1] - row[j])
    return 2 * hwhm


def gauss_pixels_1d(sigma, n):
    edges = np.arange(-n, n + 2) - 0.5
    return np.diff(special.erf(edges / (sigma * math.sqrt(2)))) / 2


KERNELS = {
    "gaussian": lambda fwhm: psf.gaussian_kernel(fwhm * SIG),
    "manga": lambda fwhm: psf.double_gaussian_kernel(fwhm),
    "moffat": lambda fwhm: psf.moffat_kernel(fwhm, 3.0),
    "moffat_default": lambda fwhm: psf.moffat_kernel(fwhm),
}


# --------------------------------------------------------------------------- kernel shape / symmetry
@pytest.mark.parametrize("name", sorted(KERNELS))
@pytest.mark.parametrize("fwhm", [0.3, 1.0, 2.0, 3.7, 8.0])
def test_kernel_normalised_odd_square_centred_symmetric(name, fwhm):
    k = KERNELS[name](fwhm)
    assert k.ndim == 2 and k.shape[0] == k.shape[1] and k.shape[0] % 2 == 1
    assert k.dtype == np.float64
    assert abs(k.sum() - 1.0) < 1e-13
    assert np.all(k >= 0)
    n = k.shape[0] // 2
    off = np.arange(-n, n + 1)
    assert abs(k.sum(axis=0) @ off) < 1e-13  # first moments vanish
    assert abs(k.sum(axis=1) @ off) < 1e-13
    assert k.argmax() == k.size // 2
    # exact (bitwise) symmetry under the 8 symmetries of the square
    assert np.array_equal(k, k.T)
    assert np.array_equal(k, k[::-1, :])
    assert np.array_equal(k, k[:, ::-1])


@settings(max_examples=25, deadline=None)
@given(fwhm=st.floats(0.2, 12.0), frac=st.floats(1e-6, 0.5))
def test_property_double_gaussian_sum_and_symmetry(fwhm, frac):
    k = psf.double_gaussian_kernel(fwhm, truncate_fraction=frac)
    assert k.shape[0] % 2 == 1 and abs(k.sum() - 1) < 1e-12
    assert np.array_equal(k, k[::-1, ::-1]) and np.array_equal(k, k.T)


def test_tiny_fwhm_gives_delta():
    k = psf.gaussian_kernel(0.05)
    assert k.shape == (1, 1) and k[0, 0] == 1.0


# --------------------------------------------------------------------------- FWHM and exact integrals
@pytest.mark.parametrize(
    "make",
    [
        lambda: psf.gaussian_kernel(20.0 * SIG),
        lambda: psf.moffat_kernel(20.0, 4.765),
        lambda: psf.moffat_kernel(20.0, 2.5, truncate_fraction=1e-3),
    ],
    ids=["gaussian", "moffat4.765", "moffat2.5"],
)
def test_measured_fwhm_matches_request(make):
    assert measured_fwhm(make()) == pytest.approx(20.0, rel=0.01)


def test_double_gaussian_equals_weighted_pixel_integrals():
    fwhm = 2.5
    k = psf.double_gaussian_kernel(fwhm)
    n = k.shape[0] // 2
    # flux of the untruncated profile inside the (2n+1)^2 footprint, written out independently
    s1 = fwhm / (1.05 * 2 * math.sqrt(2 * math.log(2)))
    L = n + 0.5
    inside = 9 / 13 * special.erf(L / (s1 * math.sqrt(2))) ** 2 + 4 / 13 * special.erf(
        L / (2 * s1 * math.sqrt(2))
    ) ** 2
    for di, dj in [(0, 0), (0, 1), (2, -1), (-3, 3), (1, 4)]:
        expected = pixel_integral(lambda x, y: manga2d(x, y, fwhm), di, dj)
        assert k[n + di, n + dj] * inside == pytest.approx(expected, rel=1e-9)


def test_gaussian_equals_pixel_integral():
    sigma = 0.9
    k = psf.gaussian_kernel(sigma)
    n = k.shape[0] // 2
    inside = special.erf((n + 0.5) / (sigma * math.sqrt(2))) ** 2
    for di, dj in [(0, 0), (1, 1), (0, -2), (3, 1)]:
        expected = pixel_integral(lambda x, y: gauss2d(x, y, sigma), di, dj)
        assert k[n + di, n + dj] * inside == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("fwhm,beta", [(1.0, 2.5), (1.5, 4.765), (0.6, 3.0)])
def test_moffat_quadrature_accuracy(fwhm, beta):
    k = psf.moffat_kernel(fwhm, beta)
    n = k.shape[0] // 2
    centre = pixel_integral(lambda x, y: moffat2d(x, y, fwhm, beta), 0, 0)
    for di, dj in [(0, 1), (1, 1), (2, -1)]:
        expected = pixel_integral(lambda x, y: moffat2d(x, y, fwhm, beta), di, dj) / centre
        assert k[n + di, n + dj] / k[n, n] == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("model", ["gaussian", "manga", "moffat"])
def test_pixel_integration_vs_centre_sampling(model):
    def centre_sampled(kernel, fwhm):
        n = kernel.shape[0] // 2
        yy, xx = np.mgrid[-n : n + 1, -n : n + 1].astype(float)
        if model == "gaussian":
            v = gauss2d(xx, yy, fwhm * SIG)
        elif model == "manga":
            v = manga2d(xx, yy, fwhm)
        else:
            v = moffat2d(xx, yy, fwhm, 4.765)
        return v / v.sum()

    make = {"gaussian": lambda f: psf.gaussian_kernel(f * SIG), "manga": psf.double_gaussian_kernel,
            "moffat": psf.moffat_kernel}[model]
    small = make(2.0)
    rel = abs(small[small.shape[0] // 2].max() / centre_sampled(small, 2.0).max() - 1)
    assert rel > 0.03  # centre sampling overestimates the peak pixel by several per cent
    big = make(50.0)
    assert np.max(np.abs(big - centre_sampled(big, 50.0))) < 1e-3 * big.max()


# --------------------------------------------------------------------------- truncation
@pytest.mark.parametrize("model,beta", [("gaussian", None), ("manga", None), ("moffat", 2.0), ("moffat", None)])
@pytest.mark.parametrize("frac", [1e-2, 1e-4, 1e-6])
def test_truncation_respects_fraction(model, beta, frac):
    fwhm = 3.3
    r_t = psf.truncation_radius(model, fwhm, frac, beta=beta)
    peak = psf.radial_profile(0.0, model, fwhm, beta=beta)
    assert psf.radial_profile(r_t, model, fwhm, beta=beta) == pytest.approx(frac * peak, rel=1e-8)
    n = psf.half_width(r_t)
    # outside the footprint (radius >= n + 1/2) the profile is below the threshold ...
    assert psf.radial_profile(n + 0.5, model, fwhm, beta=beta) <= frac * peak
    # ... and n is the smallest such half-width
    assert psf.radial_profile(n - 0.5, model, fwhm, beta=beta) > frac * peak
    if model == "gaussian":
        k = psf.gaussian_kernel(fwhm * SIG, truncate_fraction=frac)
    elif model == "manga":
        k = psf.double_gaussian_kernel(fwhm, truncate_fraction=frac)
    else:
        k = psf.moffat_kernel(fwhm, beta or psf.DEFAULT_MOFFAT_BETA, truncate_fraction=frac)
    assert k.shape == (2 * n + 1, 2 * n + 1)


def test_gaussian_truncated_flux_below_fraction():
    sigma, frac = 1.7, 1e-4
    n = psf.gaussian_kernel(sigma, truncate_fraction=frac).shape[0] // 2
    lost = 1 - special.erf((n + 0.5) / (sigma * math.sqrt(2))) ** 2
    assert 0 < lost <= frac
    assert psf.gaussian_kernel(sigma, truncate_fraction=1e-8).shape[0] > 2 * n + 1


def test_trim_kernel():
    k = np.full((7, 7), 1e-7)
    k[2:5, 2:5] = 1.0
    k[3, 0] = 0.5  # one bright pixel at Chebyshev distance 3 keeps the full size
    assert psf.trim_kernel(k, 1e-4).shape == (7, 7)
    k[3, 0] = 1e-7
    t = psf.trim_kernel(k, 1e-4)
    assert t.shape == (3, 3) and t.sum() == pytest.approx(1.0) and np.allclose(t, 1 / 9)


# --------------------------------------------------------------------------- user kernels
def test_resample_onto_own_scale_is_unchanged():
    rng = np.random.default_rng(3)
    img = rng.random((9, 9))
    img /= img.sum()
    out = psf.resample_kernel_image(img, 0.3, 0.3, centre="geometric")
    assert out.shape == (9, 9)
    np.testing.assert_allclose(out, img, rtol=0, atol=1e-15)
    sym = img + img[::-1] + img[:, ::-1] + img[::-1, ::-1]
    sym /= sym.sum()
    np.testing.assert_allclose(psf.resample_kernel_image(sym, 0.3, 0.3), sym, rtol=0, atol=1e-15)


@pytest.mark.parametrize("coarse", [0.5, 0.4])
def test_resample_fine_gaussian_matches_analytic(coarse):
    sigma, fine, nf = 0.6, 0.03, 241  # arcsec; the fine image covers +-3.6" = 6 sigma
    p = gauss_pixels_1d(sigma / fine, nf // 2)
    img = np.outer(p, p)
    out = psf.resample_kernel_image(img, fine, coarse)
    n = out.shape[0] // 2
    assert n == psf.half_width(nf * fine / 2 / coarse)
    q = gauss_pixels_1d(sigma / coarse, n)
    truth = np.outer(q, q)
    truth /= truth.sum()
    assert np.max(np.abs(out - truth)) < 1e-3 * truth.max()
    assert out.sum() == pytest.approx(1.0, abs=1e-14)


def test_resample_recentres_on_centroid():
    img = np.zeros((6, 6))
    img[2:4, 3:5] = 1.0  # centroid at (3, 4) in pixel units, off the geometric centre (3, 3)
    out = psf.resample_kernel_image(img, 1.0, 1.0)
    n = out.shape[0] // 2
    off = np.arange(-n, n + 1)
    assert abs(out.sum(axis=0) @ off) < 1e-12 and abs(out.sum(axis=1) @ off) < 1e-12
    assert out.sum() == pytest.approx(1.0)


def test_resample_coarsens_by_integer_factor_exactly():
    img = np.arange(1.0, 37.0).reshape(6, 6)
    img = img + img[::-1, ::-1]  # centroid at the geometric centre
    out = psf.resample_kernel_image(img, 0.25, 0.5, centre="geometric")
    # half-extent 3 input px = 1.5 coarse px -> n = 1; coarse edges fall on input edges 0, 2, 4, 6
    block = img.reshape(3, 2, 3, 2).sum(axis=(1, 3))
    assert out.shape == (3, 3)
    np.testing.assert_allclose(out, block / block.sum(), rtol=1e-13)


# --------------------------------------------------------------------------- Seeing
def test_seeing_kernels_dispatch():
    np.testing.assert_array_equal(
        Seeing(fwhm_arcsec=1.5).kernel(0.5), psf.double_gaussian_kernel(3.0)
    )
    np.testing.assert_array_equal(
        Seeing(fwhm_arcsec=1.0, model="gaussian").kernel(0.25), psf.gaussian_kernel(4.0 * SIG)
    )
    # a constant-FWHM Seeing ignores wavelengths
    np.testing.assert_array_equal(
        Seeing(fwhm_arcsec=1.5).kernel(0.5, wavelength_angstrom=[4000.0, 9000.0]),
        psf.double_gaussian_kernel(3.0),
    )
    np.testing.assert_array_equal(
        Seeing(fwhm_arcsec=1.0, model="moffat", beta=3.0).kernel(0.5), psf.moffat_kernel(2.0, 3.0)
    )
    img = np.outer(gauss_pixels_1d(2.0, 6), gauss_pixels_1d(2.0, 6))
    s = Seeing(fwhm_arcsec=0.94, model="kernel", kernel_image=img, kernel_pixel_arcsec=0.2)
    k = s.kernel(0.2)
    assert k.shape == (13, 13)
    np.testing.assert_allclose(k, img / img.sum(), atol=1e-15)
    assert not s.kernel_image.flags.writeable


def test_wavelength_scaling_formula():
    s = Seeing(fwhm_arcsec=1.2, wavelength_dependent=True)
    lam = np.array([3600.0, 5400.0, 7000.0, 10300.0])
    np.testing.assert_allclose(s.fwhm_at(lam), 1.2 * (lam / 5400.0) ** (-0.2), rtol=1e-15)
    assert s.fwhm_at(5400.0) == 1.2 and s.fwhm_at() == 1.2
    s2 = Seeing(fwhm_arcsec=1.2, reference_wavelength_angstrom=6000.0, wavelength_exponent=-0.3,
                wavelength_dependent=True)
    assert s2.fwhm_at(3000.0) == pytest.approx(1.2 * 2**0.3)
    np.testing.assert_array_equal(Seeing(fwhm_arcsec=1.2).fwhm_at(lam), np.full(4, 1.2))
    # wavelength-dependent kernels: 32 ** -0.2 = 1/2 halves the FWHM
    g = Seeing(fwhm_arcsec=2.0, model="gaussian", wavelength_dependent=True)
    np.testing.assert_allclose(g.kernel(0.5, wavelength_angstrom=5400.0 * 32), psf.gaussian_kernel(2.0 * SIG))
    # kernel image stretched with the FWHM: at 32x the reference wavelength it shrinks by 2
    img = np.outer(gauss_pixels_1d(4.0, 16), gauss_pixels_1d(4.0, 16))
    u = Seeing(fwhm_arcsec=1.0, model="kernel", kernel_image=img, kernel_pixel_arcsec=0.1,
               wavelength_dependent=True)
    np.testing.assert_allclose(
        u.kernel(0.1, wavelength_angstrom=5400.0 * 32),
        psf.trim_kernel(psf.resample_kernel_image(img, 0.05, 0.1)),
        atol=1e-15,
    )


@pytest.mark.parametrize("tolerance", [0.002, 0.01, 0.05])
@pytest.mark.parametrize("descending", [False, True])
def test_channel_blocks_tolerance_and_coverage(tolerance, descending):
    lam = np.geomspace(3600.0, 10300.0, 1500)
    if descending:
        lam = lam[::-1]
    s = Seeing(fwhm_arcsec=1.5, wavelength_dependent=True)
    blocks = s.channel_blocks(lam, tolerance=tolerance)
    assert blocks[0].start == 0 and blocks[-1].stop == lam.size
    for a, b in zip(blocks[:-1], blocks[1:]):
        assert a.stop == b.start and a.stop > a.start
    fwhm = s.fwhm_at(lam)
    for i, blk in enumerate(blocks):
        f = fwhm[blk]
        assert f.max() / f.min() < 1 + tolerance
        if i < len(blocks) - 1:  # greedy: one more channel would break the tolerance
            g = fwhm[blk.start : blk.stop + 1]
            assert g.max() / g.min() >= 1 + tolerance
    # in log FWHM (uniform step d here), each block spans < L = log(1 + tol) but, with the next
    # step, >= L; blocks are separated by one step: (span + d) / (L + d) < B <= span / L + 1
    span = abs(math.log(fwhm[-1] / fwhm[0]))
    d = span / (lam.size - 1)
    L = math.log1p(tolerance)
    assert (span + d) / (L + d) < len(blocks) <= span / L + 1


def test_channel_blocks_single_when_not_dependent():
    lam = np.linspace(3600.0, 10300.0, 50)
    assert Seeing(fwhm_arcsec=1.0).channel_blocks(lam) == [slice(0, 50)]
    s = Seeing(fwhm_arcsec=1.0, wavelength_dependent=True, wavelength_exponent=0.0)
    assert s.channel_blocks(lam) == [slice(0, 50)]
    assert Seeing(fwhm_arcsec=1.0, wavelength_dependent=True).channel_blocks([5000.0]) == [slice(0, 1)]


def test_to_attrs_and_equality():
    a = Seeing(fwhm_arcsec=1.3, model="moffat", wavelength_dependent=True).to_attrs()
    assert a["seeing_model"] == "moffat" and a["seeing_beta"] == 4.765
    assert a["seeing_fwhm_arcsec"] == 1.3 and a["seeing_wavelength_dependent"] == 1
    assert a["seeing_reference_wavelength_angstrom"] == 5400.0
    assert a["seeing_wavelength_exponent"] == -0.2
    assert "seeing_beta" not in Seeing(fwhm_arcsec=1.3).to_attrs()
    img = np.ones((3, 3))
    s1 = Seeing(fwhm_arcsec=1.0, model="kernel", kernel_image=img, kernel_pixel_arcsec=0.5)
    s2 = Seeing(fwhm_arcsec=1.0, model="kernel", kernel_image=img.copy(), kernel_pixel_arcsec=0.5)
    s3 = Seeing(fwhm_arcsec=1.0, model="kernel", kernel_image=2 * img, kernel_pixel_arcsec=0.5)
    assert s1 == s2 and hash(s1) == hash(s2) and s1 != s3
    attrs = s1.to_attrs()
    assert attrs["seeing_kernel_shape"] == [3, 3] and len(attrs["seeing_kernel_sha256"]) == 64
    assert attrs["seeing_kernel_sha256"] != s3.to_attrs()["seeing_kernel_sha256"]
    assert Seeing(fwhm_arcsec=1, model="MaNGA") == Seeing(fwhm_arcsec=1.0)
    with pytest.raises(AttributeError):
        s1.fwhm_arcsec = 2.0  # frozen


def test_as_seeing():
    s = Seeing(fwhm_arcsec=1.1, model="gaussian")
    assert as_seeing(s) is s
    assert as_seeing(None) is None
    assert as_seeing(1.5) == Seeing(fwhm_arcsec=1.5)
    assert as_seeing(np.float32(2.0)).fwhm_arcsec == 2.0
    assert as_seeing({"fwhm_arcsec": 1.0, "model": "moffat", "beta": 2.0}).beta == 2.0


# --------------------------------------------------------------------------- validation
GOOD_IMG = np.ones((3, 3))
BAD_SEEING = [
    (dict(fwhm_arcsec=0.0), "fwhm_arcsec"),
    (dict(fwhm_arcsec=-1.0), "fwhm_arcsec"),
    (dict(fwhm_arcsec=25.0), "<= 20"),
    (dict(fwhm_arcsec=float("nan")), "finite"),
    (dict(fwhm_arcsec=float("inf")), "finite"),
    (dict(fwhm_arcsec="wide"), "real number"),
    (dict(fwhm_arcsec=1.0, model="airy"), "'manga', 'gaussian', 'moffat', 'kernel'"),
    (dict(fwhm_arcsec=1.0, model="moffat", beta=1.0), "beta must be > 1"),
    (dict(fwhm_arcsec=1.0, model="moffat", beta=0.3), "beta must be > 1"),
    (dict(fwhm_arcsec=1.0, model="gaussian", beta=3.0), "only to model='moffat'"),
    (dict(fwhm_arcsec=1.0, model="kernel", kernel_pixel_arcsec=0.5), "missing: kernel_image"),
    (dict(fwhm_arcsec=1.0, model="kernel", kernel_image=GOOD_IMG), "missing: kernel_pixel_arcsec"),
    (dict(fwhm_arcsec=1.0, model="kernel", kernel_image=-GOOD_IMG, kernel_pixel_arcsec=0.5), "non-negative"),
    (dict(fwhm_arcsec=1.0, model="kernel", kernel_image=np.array([[1.0, np.nan]]), kernel_pixel_arcsec=0.5),
     "NaN"),
    (dict(fwhm_arcsec=1.0, model="kernel", kernel_image=np.zeros((3, 3)), kernel_pixel_arcsec=0.5),
     "positive sum"),
    (dict(fwhm_arcsec=1.0, model="kernel", kernel_image=np.ones((2, 3, 3)), kernel_pixel_arcsec=0.5), "2-D"),
    (dict(fwhm_arcsec=1.0, model="kernel", kernel_image=GOOD_IMG, kernel_pixel_arcsec=0.0), "kernel_pixel_arcsec"),
    (dict(fwhm_arcsec=1.0, kernel_image=GOOD_IMG), "only to model='kernel'"),
    (dict(fwhm_arcsec=1.0, truncate_fraction=0.0), "truncate_fraction"),
    (dict(fwhm_arcsec=1.0, truncate_fraction=1.0), "truncate_fraction"),
    (dict(fwhm_arcsec=1.0, wavelength_dependent="yes"), "True or False"),
    (dict(fwhm_arcsec=1.0, reference_wavelength_angstrom=-5400.0), "reference_wavelength_angstrom"),
]


@pytest.mark.parametrize("kwargs,match", BAD_SEEING, ids=[str(i) for i in range(len(BAD_SEEING))])
def test_seeing_validation(kwargs, match):
    with pytest.raises(ValidationError, match=match) as info:
        Seeing(**kwargs)
    assert isinstance(info.value, ValueError) and isinstance(info.value, RifsError)


def test_seeing_method_validation():
    dep = Seeing(fwhm_arcsec=1.0, wavelength_dependent=True)
    with pytest.raises(ValidationError, match="needs wavelength_angstrom"):
        dep.kernel(0.5)
    with pytest.raises(ValidationError, match="single number"):
        dep.kernel(0.5, wavelength_angstrom=np.array([5000.0, 6000.0]))
    for bad in (0.0, -0.5, float("nan")):
        with pytest.raises(ValidationError, match="pixel_scale_arcsec"):
            Seeing(fwhm_arcsec=1.0).kernel(bad)
    with pytest.raises(ValidationError, match="strictly increasing"):
        dep.channel_blocks(np.array([5000.0, 6000.0, 5500.0]))
    with pytest.raises(ValidationError, match="tolerance"):
        dep.channel_blocks(np.array([5000.0, 6000.0]), tolerance=0.0)
    with pytest.raises(ValidationError, match="> 0 Angstrom"):
        dep.fwhm_at(np.array([5000.0, -1.0]))
    with pytest.raises(ValidationError, match="1-D"):
        dep.channel_blocks(np.ones((2, 2)) * 5000.0)
    for bad in ("1.5", True, [1.0]):
        with pytest.raises(ValidationError, match="seeing must be"):
            as_seeing(bad)
    with pytest.raises(ValidationError, match="valid keys"):
        as_seeing({"fwhm": 1.0})


def test_kernel_function_validation():
    with pytest.raises(ValidationError, match="sigma_pixels"):
        psf.gaussian_kernel(0.0)
    with pytest.raises(ValidationError, match="fwhm_pixels"):
        psf.double_gaussian_kernel(-2.0)
    with pytest.raises(ValidationError, match="beta must be > 1"):
        psf.moffat_kernel(2.0, 1.0)
    with pytest.raises(ValidationError, match="truncate_fraction"):
        psf.gaussian_kernel(1.0, truncate_fraction=2.0)
    with pytest.raises(ValidationError, match="quadrature_order"):
        psf.moffat_kernel(2.0, quadrature_order=0)
    with pytest.raises(ValidationError, match="coarser pixel scale"):
        psf.gaussian_kernel(5000.0)
    with pytest.raises(ValidationError, match="target_pixel_arcsec"):
        psf.resample_kernel_image(GOOD_IMG, 0.5, 0.0)
    with pytest.raises(ValidationError, match="odd-sized square"):
        psf.trim_kernel(np.ones((4, 4)))
    with pytest.raises(ValidationError, match="'gaussian', 'manga', 'moffat'"):
        psf.radial_profile(1.0, "airy", 2.0)
