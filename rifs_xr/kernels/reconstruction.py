"""Reconstruction kernels: fibre spectra -> regular spaxel grid (numpy/scipy only).

Raw weights ``w`` (output spaxel x fibre, sparse) come from
:func:`shepard_weights` (modified Shepard, MaNGA DRP) or
:func:`drizzle_weights` (aperture overlap, SAMI/paper).  :func:`combine`
applies them to a block of channels with per-channel fibre validity, all
channels at once (DESIGN §2)::

    num = (alpha * w) @ (m * F)        den = w @ m          I = num / den
    V   = (alpha**2 * w**2) @ (m * V_f) / den**2

With ``normalise=False`` (the paper's intensity-conserving drizzle) the
denominator is dropped: ``I = (alpha * w) @ (m * F)``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .overlap import circle_pixel_patches, patches_to_csr

__all__ = ["MASK_BITS", "grid_centres", "shepard_weights", "drizzle_weights", "combine"]

#: Mask bits of reconstructed cubes (bit numbers as MaNGA's MANGA_DRP3PIXMASK).
MASK_BITS: dict[str, int] = {"NOCOV": 0, "LOWCOV": 1, "DONOTUSE": 10}


def grid_centres(n: int, spaxel_arcsec: float) -> np.ndarray:
    """Spaxel centres (arcsec from the grid centre) of an ``n``-spaxel axis.

    Examples
    --------
    >>> grid_centres(4, 0.5)
    array([-0.75, -0.25,  0.25,  0.75])
    """
    return (np.arange(n) + 0.5 - n / 2) * spaxel_arcsec


def shepard_weights(
    x_arcsec: np.ndarray,
    y_arcsec: np.ndarray,
    shape: tuple[int, int],
    spaxel_arcsec: float,
    *,
    sigma_arcsec: float = 0.7,
    rlim_arcsec: float = 1.6,
) -> sp.csr_matrix:
    """Modified-Shepard raw weights ``w = exp(-r**2 / 2 sigma**2)`` for ``r <= rlim``.

    Parameters
    ----------
    x_arcsec, y_arcsec : ndarray, shape (n_fibre,)
        Fibre centres, arcsec from the grid centre.
    shape : (ny, nx)
        Output grid.
    spaxel_arcsec : float
        Output spaxel size, arcsec.
    sigma_arcsec, rlim_arcsec : float
        Gaussian width and cut-off radius, arcsec.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (ny * nx, n_fibre)

    Examples
    --------
    >>> w = shepard_weights(np.array([0.0]), np.array([0.0]), (4, 4), 0.5)
    >>> w.shape, round(float(w.max()), 6)
    ((16, 1), 0.880249)
    """
    ny, nx = shape
    x = np.asarray(x_arcsec, float)
    y = np.asarray(y_arcsec, float)
    # only spaxels within rlim of a fibre matter: a patch of half-width rlim around each fibre
    half = int(np.ceil(rlim_arcsec / spaxel_arcsec)) + 1
    jc = np.floor(x / spaxel_arcsec + nx / 2).astype(np.int64)
    ic = np.floor(y / spaxel_arcsec + ny / 2).astype(np.int64)
    offs = np.arange(-half, half + 1)
    cols = jc[:, None] + offs[None, :]
    rows = ic[:, None] + offs[None, :]
    dx = (cols - nx / 2 + 0.5) * spaxel_arcsec - x[:, None]
    dy = (rows - ny / 2 + 0.5) * spaxel_arcsec - y[:, None]
    r2 = dx[:, None, :] ** 2 + dy[:, :, None] ** 2
    w = np.exp(-0.5 * r2 / sigma_arcsec**2)
    inside = (
        (r2 <= rlim_arcsec**2)
        & ((rows >= 0) & (rows < ny))[:, :, None]
        & ((cols >= 0) & (cols < nx))[:, None, :]
    )
    n = x.size
    fibre = np.broadcast_to(np.arange(n)[:, None, None], w.shape)[inside]
    spaxel = (rows[:, :, None] * nx + cols[:, None, :])[inside]
    return sp.csr_matrix((w[inside], (spaxel, fibre)), shape=(ny * nx, n))


def drizzle_weights(
    x_arcsec: np.ndarray,
    y_arcsec: np.ndarray,
    drop_diameter_arcsec: np.ndarray,
    shape: tuple[int, int],
    spaxel_arcsec: float,
    *,
    method: str = "exact",
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Drizzle raw weights: overlap area (in spaxels) of each fibre's drop with each spaxel.

    Returns the ``(ny * nx, n_fibre)`` matrix and each drop's total area in
    spaxels on an unbounded grid (``1 / alpha`` of the paper, eq. 7).

    Examples
    --------
    >>> w, area = drizzle_weights(np.array([0.0]), np.array([0.0]), np.array([1.0]), (6, 6), 0.5)
    >>> bool(np.isclose(area[0], np.pi)), bool(np.isclose(w.sum(), np.pi))
    (True, True)
    """
    ny, nx = shape
    xp = nx / 2 + np.asarray(x_arcsec, float) / spaxel_arcsec
    yp = ny / 2 + np.asarray(y_arcsec, float) / spaxel_arcsec
    rp = np.asarray(drop_diameter_arcsec, float) / 2 / spaxel_arcsec
    row0, col0, patches = circle_pixel_patches(xp, yp, np.broadcast_to(rp, xp.shape), method=method)
    area = patches.sum(axis=(1, 2))
    matrix, _ = patches_to_csr(row0, col0, patches, shape)
    return matrix.T.tocsr(), area


def combine(
    weights: sp.csr_matrix,
    alpha: np.ndarray,
    flux: np.ndarray,
    valid: np.ndarray,
    variance: np.ndarray | None = None,
    *,
    normalise: bool = True,
    low_coverage: float | None = None,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """Reconstruct a block of channels.

    Parameters
    ----------
    weights : scipy.sparse matrix, shape (n_spaxel, n_fibre)
        Raw weights ``w``.
    alpha : ndarray, shape (n_fibre,)
        Per-fibre scaling (flux per fibre -> flux per spaxel).
    flux : ndarray, shape (n_fibre, n_channel)
    valid : ndarray of bool, shape (n_fibre, n_channel)
        Fibre-channels to use.
    variance : ndarray, shape (n_fibre, n_channel), optional
        Fibre variances (ignored where not valid).
    normalise : bool
        Divide by ``den = w @ m`` (True) or not (intensity-conserving drizzle).
    low_coverage : float, optional
        Spaxels whose ``den`` is below this value get the LOWCOV bit.

    Returns
    -------
    cube : ndarray, shape (n_spaxel, n_channel)
    variance : ndarray or None, shape (n_spaxel, n_channel)
    den : ndarray, shape (n_spaxel, n_channel)
        ``w @ m`` (coverage depth).
    mask : ndarray of int32, shape (n_spaxel, n_channel)
        Bit mask (:data:`MASK_BITS`).

    Examples
    --------
    >>> w = sp.csr_matrix(np.array([[1.0, 1.0], [0.0, 0.0]]))
    >>> cube, var, den, mask = combine(w, np.ones(2), np.array([[2.0], [4.0]]), np.ones((2, 1), bool))
    >>> cube.ravel(), mask.ravel()
    (array([3., 0.]), array([   0, 1025], dtype=int32))
    """
    m = valid.astype(np.float64)
    f = np.where(valid, flux, 0.0).astype(np.float64, copy=False)
    scaled = weights.multiply(alpha[None, :]).tocsr()
    num = np.asarray(scaled @ f)
    den = np.asarray(weights @ m)
    covered = den > 0
    if normalise:
        safe = np.where(covered, den, 1.0)
        cube = np.where(covered, num / safe, 0.0)
    else:
        safe = np.ones_like(den)
        cube = np.where(covered, num, 0.0)
    var_out = None
    if variance is not None:
        v = np.where(valid, variance, 0.0).astype(np.float64, copy=False)
        sq = scaled.multiply(scaled).tocsr()
        var_out = np.where(covered, np.asarray(sq @ v) / safe**2, 0.0)
    mask = np.zeros(den.shape, dtype=np.int32)
    nocov = ~covered
    mask[nocov] |= (1 << MASK_BITS["NOCOV"]) | (1 << MASK_BITS["DONOTUSE"])
    if low_coverage is not None:
        low = covered & (den < low_coverage)
        mask[low] |= (1 << MASK_BITS["LOWCOV"]) | (1 << MASK_BITS["DONOTUSE"])
    return cube, var_out, den, mask
