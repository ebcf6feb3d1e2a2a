"""Gaussian line-spread-function kernels along a channel axis (numpy/scipy only).

The LSF is a linear operator on each spectrum.  It is built once as a banded
sparse matrix ``K`` of shape ``(n_channel, n_channel)``:

    ``K[i, j]`` = fraction of a Gaussian centred on the centre of input
    channel ``j``, with standard deviation ``sigma[j]`` (channel-axis units),
    that falls between the edges of output channel ``i``.

The fractions are exact integrals (differences of ``erf``/``erfc`` at channel
edges), so non-uniform and log-spaced grids need no approximation and a line
narrower than a channel is handled correctly.  A spectrum ``s`` (one value per
channel, e.g. flux per channel) becomes ``K @ s``; a row-stacked array
``rss`` of shape ``(fibre, channel)`` becomes ``rss @ K.T``, and its variance
``V`` becomes ``V @ (K ** 2).T``.

Conventions
-----------
Channel edges
    Channel ``i`` covers ``[e[i], e[i + 1])``.  On a linear (or any
    non-logarithmic) grid the inner edges are the arithmetic midpoints of
    adjacent centres; on a log-spaced grid (constant ratio of adjacent
    centres, e.g. MaNGA LOGCUBE / LOGRSS) they are the geometric midpoints
    ``sqrt(c[i] c[i + 1])``.  The two end edges are extrapolated by half the
    adjacent spacing (arithmetic or geometric).  See :func:`channel_edges`.
Input channel content
    The content of input channel ``j`` is placed at its centre.  A line
    filling a single channel of width ``d`` therefore comes out as a Gaussian
    of the requested ``sigma`` integrated over the output channels; its
    second moment measured at channel centres is ``sigma**2 + d**2 / 12``
    (the usual binning term).
Truncation
    Each column is evaluated over the output channels that overlap
    ``centre +- truncate * sigma`` (default ``truncate = 8``: the neglected
    tails hold ``erfc(8 / sqrt(2)) ~ 1.2e-15`` of the flux).  Columns that are
    fully inside the axis therefore sum to 1 to ~1e-15.
Ends of the axis
    Flux that the Gaussian spreads beyond the first or last channel edge is
    lost (column sums < 1 within a few sigma of the ends), unless
    ``normalise=True`` rescales every column to sum to 1 (which conserves
    flux exactly but skews the kernel near the ends).
Zero sigma
    A column with ``sigma[j] == 0`` is the identity (``K[j, j] = 1``).
Direction
    The channel centres must be strictly monotonic; ascending and descending
    axes are both accepted.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy import special

from .._validate import finite_number, float_array, one_of
from ..errors import ValidationError

__all__ = [
    "FWHM_TO_SIGMA",
    "SPEED_OF_LIGHT_KMS",
    "DEFAULT_TRUNCATE",
    "SPACINGS",
    "is_log_spaced",
    "channel_edges",
    "lsf_matrix",
    "convolve_spectra",
    "kernel_half_width",
    "kernel_rows",
]

#: sigma = FWHM * FWHM_TO_SIGMA for a Gaussian, i.e. 1 / (2 sqrt(2 ln 2)).
FWHM_TO_SIGMA: float = 1.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))

#: Speed of light in km s-1 (exact, SI definition).
SPEED_OF_LIGHT_KMS: float = 299792.458

#: Default half-width of each kernel column in units of its sigma.
DEFAULT_TRUNCATE: float = 8.0

#: Accepted values of the ``spacing`` argument.
SPACINGS: tuple[str, ...] = ("auto", "linear", "log")

_LOG_RTOL = 1e-6


def _centres(channel_centres: np.ndarray) -> np.ndarray:
    c = float_array("channel_centres", channel_centres, ndim=1)
    if c.size < 2:
        raise ValidationError(
            f"channel_centres must hold at least 2 channels to define channel edges, got {c.size}; "
            "pass the full channel axis"
        )
    d = np.diff(c)
    if not (np.all(d > 0) or np.all(d < 0)):
        raise ValidationError(
            "channel_centres must be strictly increasing or strictly decreasing; "
            f"got {int(np.count_nonzero(d == 0))} repeated and a mix of increasing/decreasing steps; "
            "sort the channel axis (and the data with it)"
        )
    return c


def is_log_spaced(channel_centres: np.ndarray, *, rtol: float = _LOG_RTOL) -> bool:
    """Whether the centres have a constant ratio but not a constant difference.

    Parameters
    ----------
    channel_centres : array_like, shape (n,)
        Channel centres (any units), strictly monotonic.
    rtol : float, optional
        Relative tolerance on the constancy of the steps (default 1e-6).

    Returns
    -------
    bool
        True for a logarithmic grid (all centres of one sign, constant
        ``c[i + 1] / c[i]``), False otherwise (a linear grid is False).

    Examples
    --------
    >>> import numpy as np
    >>> is_log_spaced(3600.0 * 10 ** (1e-4 * np.arange(50)))
    True
    >>> is_log_spaced(np.arange(50.0))
    False
    """
    c = _centres(channel_centres)
    if not (np.all(c > 0) or np.all(c < 0)):
        return False
    dl = np.diff(np.log(np.abs(c)))
    d = np.diff(c)
    log_const = np.ptp(dl) <= rtol * np.abs(dl).mean()
    lin_const = np.ptp(d) <= rtol * np.abs(d).mean()
    return bool(log_const and not lin_const)


def channel_edges(channel_centres: np.ndarray, *, spacing: str = "auto") -> np.ndarray:
    """Channel edges (n + 1 values) from channel centres.

    Parameters
    ----------
    channel_centres : array_like, shape (n,)
        Channel centres in channel-axis units (km s-1, Angstrom, ...),
        strictly monotonic, ``n >= 2``.
    spacing : {"auto", "linear", "log"}, optional
        ``"linear"``: arithmetic midpoints; ``"log"``: geometric midpoints
        (centres must all have the same sign); ``"auto"`` (default): ``"log"``
        when :func:`is_log_spaced`, else ``"linear"``.  The two end edges are
        extrapolated by half the adjacent (arithmetic or geometric) step.

    Returns
    -------
    numpy.ndarray, shape (n + 1,)
        Edges in the units of the centres, monotonic in the same direction.

    Raises
    ------
    ValidationError
        If the centres are not finite, not strictly monotonic, fewer than 2,
        or not all of one sign with ``spacing="log"``.

    Examples
    --------
    >>> import numpy as np
    >>> channel_edges(np.array([0.0, 1.0, 2.0]))
    array([-0.5,  0.5,  1.5,  2.5])
    >>> channel_edges(np.array([1.0, 10.0, 100.0])).round(2).tolist()  # log grid
    [0.32, 3.16, 31.62, 316.23]
    """
    c = _centres(channel_centres)
    spacing = one_of("spacing", spacing, SPACINGS)
    if spacing == "auto":
        spacing = "log" if is_log_spaced(c) else "linear"
    if spacing == "log":
        if not (np.all(c > 0) or np.all(c < 0)):
            raise ValidationError(
                "spacing='log' needs channel centres all of one sign (e.g. wavelengths > 0); "
                f"got values from {c.min()!r} to {c.max()!r}; use spacing='linear'"
            )
        sign = 1.0 if c[0] > 0 else -1.0
        lc = np.log(np.abs(c))
        le = np.empty(c.size + 1)
        le[1:-1] = 0.5 * (lc[1:] + lc[:-1])
        le[0] = lc[0] - 0.5 * (lc[1] - lc[0])
        le[-1] = lc[-1] + 0.5 * (lc[-1] - lc[-2])
        return sign * np.exp(le)
    e = np.empty(c.size + 1)
    e[1:-1] = 0.5 * (c[1:] + c[:-1])
    e[0] = c[0] - 0.5 * (c[1] - c[0])
    e[-1] = c[-1] + 0.5 * (c[-1] - c[-2])
    return e


def _interval_mass(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mass of a unit Gaussian between ``a*sqrt(2)`` and ``b*sqrt(2)`` (a <= b), accurate in the tails."""
    right = 0.5 * (special.erfc(a) - special.erfc(b))  # both >= 0: difference of upper tails
    left = 0.5 * (special.erfc(-b) - special.erfc(-a))  # both <= 0: difference of lower tails
    mid = 0.5 * (special.erf(b) - special.erf(a))
    return np.where(a >= 0, right, np.where(b <= 0, left, mid))


def lsf_matrix(
    channel_centres: np.ndarray,
    sigma_per_channel: float | np.ndarray,
    *,
    spacing: str = "auto",
    truncate: float = DEFAULT_TRUNCATE,
    normalise: bool = False,
) -> sp.csr_matrix:
    """Sparse Gaussian LSF operator ``K`` with exact channel integration.

    Parameters
    ----------
    channel_centres : array_like, shape (n,)
        Channel centres in channel-axis units (e.g. km s-1 or Angstrom),
        strictly monotonic, ``n >= 2``.
    sigma_per_channel : float or array_like, shape (n,)
        Standard deviation of the Gaussian centred on each *input* channel,
        in channel-axis units, ``>= 0`` (0 = identity for that channel).
    spacing : {"auto", "linear", "log"}, optional
        How channel edges are derived from the centres (:func:`channel_edges`).
    truncate : float, optional
        Half-width of each column in sigma (default 8, i.e. tails of ~1e-15
        neglected); must be >= 1.
    normalise : bool, optional
        If True, rescale every column to sum to 1 (flux that would leave the
        axis is put back in proportion).  Default False: flux beyond the
        axis ends is lost.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (n, n)
        ``K[i, j]``: fraction of input channel ``j`` that lands in output
        channel ``i``.  Apply as ``K @ spectrum`` or ``rss @ K.T``.

    Raises
    ------
    ValidationError
        Bad centres, negative or non-finite sigma, sigma of the wrong
        length, or ``truncate < 1``.

    Examples
    --------
    >>> import numpy as np
    >>> K = lsf_matrix(np.arange(50.0), 2.0)
    >>> K.shape
    (50, 50)
    >>> round(float(K[:, 25].sum()), 12)  # away from the ends
    1.0
    >>> round(float(K[:, 0].sum()), 3)  # 40% of channel 0's flux leaves the axis
    0.599
    >>> round(float(K[25, 25]), 4)  # erf(0.5 / (2 sqrt 2))
    0.1974
    """
    c = _centres(channel_centres)
    n = c.size
    s = np.asarray(sigma_per_channel, dtype=float) if not np.isscalar(sigma_per_channel) else None
    if s is None:
        s = np.full(n, finite_number("sigma_per_channel", sigma_per_channel))
    else:
        s = float_array("sigma_per_channel", s)
        if s.ndim == 0:
            s = np.full(n, float(s))
        elif s.shape != (n,):
            raise ValidationError(
                f"sigma_per_channel must be a scalar or have one value per channel ({n}), "
                f"got shape {s.shape}; pass an array of length {n}"
            )
    if np.any(s < 0):
        bad = np.flatnonzero(s < 0)
        raise ValidationError(
            f"sigma_per_channel must be >= 0; {bad.size} values are negative "
            f"(first at channel {int(bad[0])}: {s[bad[0]]!r}); give non-negative widths"
        )
    t = finite_number("truncate", truncate)
    if t < 1:
        raise ValidationError(f"truncate must be >= 1 (in sigma), got {truncate!r}; the default is {DEFAULT_TRUNCATE}")
    if not isinstance(normalise, (bool, np.bool_)):
        raise ValidationError(f"normalise must be True or False, got {normalise!r}")

    descending = c[0] > c[-1]
    if descending:
        c = c[::-1]
        s = s[::-1]
    e = channel_edges(c, spacing=spacing)

    # Output rows overlapping [c - t s, c + t s] for every input column j.
    lo = c - t * s
    hi = c + t * s
    r0 = np.searchsorted(e[1:], lo, side="right")  # first i with e[i+1] > lo
    r1 = np.searchsorted(e[:-1], hi, side="left") - 1  # last i with e[i] < hi
    cols_all = np.arange(n)
    r0 = np.minimum(np.clip(r0, 0, n - 1), cols_all)
    r1 = np.maximum(np.clip(r1, 0, n - 1), cols_all)
    counts = r1 - r0 + 1
    starts = np.cumsum(counts) - counts
    cols = np.repeat(cols_all, counts)
    rows = np.repeat(r0, counts) + (np.arange(int(counts.sum())) - np.repeat(starts, counts))

    sc = s[cols]
    zero = sc == 0
    scale = np.where(zero, 1.0, sc) * math.sqrt(2.0)
    a = (e[rows] - c[cols]) / scale
    b = (e[rows + 1] - c[cols]) / scale
    vals = _interval_mass(a, b)
    vals = np.where(zero, np.where(rows == cols, 1.0, 0.0), vals)

    if descending:
        rows = n - 1 - rows
        cols = n - 1 - cols
    K = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    K.eliminate_zeros()
    if normalise:
        colsum = np.asarray(K.sum(axis=0)).ravel()
        K = (K @ sp.diags(1.0 / colsum)).tocsr()
    K.sort_indices()
    return K


def convolve_spectra(
    flux: np.ndarray,
    kernel: sp.spmatrix,
    ivar: np.ndarray | None = None,
    *,
    max_invalid_fraction: float = 0.5,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Apply an LSF operator to row-stacked spectra, propagating inverse variance.

    Parameters
    ----------
    flux : array_like, shape (m, n)
        Spectra, one per row, channel along the last axis (flux per channel,
        any units).
    kernel : scipy.sparse matrix, shape (n_out, n)
        Operator from :func:`lsf_matrix` (``K[i, j]``: input ``j`` to output
        ``i``), or a band of its rows restricted to the input channels those
        rows touch (see :func:`kernel_rows`).
    ivar : array_like, shape (m, n), optional
        Inverse variance of ``flux`` (units of flux**-2).  An input value is
        *invalid* where ``ivar`` is not > 0 (0, negative or NaN) or ``flux``
        is not finite.
    max_invalid_fraction : float, optional
        Policy for invalid inputs (only with ``ivar``).  Invalid inputs are
        excluded and each output channel ``i`` is renormalised by
        ``w_i / (w_i - u_i)``, where ``w_i = sum_j K[i, j]`` and ``u_i`` is
        the kernel weight of output ``i`` on invalid inputs.  An output is
        itself invalid (flux 0, ivar 0) where ``u_i > max_invalid_fraction *
        w_i``.  Default 0.5; 0 invalidates every output whose (truncated)
        kernel touches an invalid input.  Must be in ``[0, 1)``.

    Returns
    -------
    flux_out : numpy.ndarray, shape (m, n_out), float64
        ``flux @ K.T`` (exactly, when every input is valid).
    ivar_out : numpy.ndarray or None, shape (m, n_out), float64
        ``1 / V_out`` with ``V_out = (m V) @ (K**2).T * (w / (w - u))**2``
        where the output is valid and ``V_out > 0``, else 0.  None without
        ``ivar``.

    Raises
    ------
    ValidationError
        Shapes that do not match the kernel, or a bad ``max_invalid_fraction``.

    Examples
    --------
    >>> import numpy as np
    >>> K = lsf_matrix(np.arange(8.0), 0.0)
    >>> f, iv = convolve_spectra(np.ones((2, 8)), K, np.full((2, 8), 4.0))
    >>> f[0, :3], iv[0, :3]
    (array([1., 1., 1.]), array([4., 4., 4.]))
    """
    f = np.asarray(flux, dtype=float)
    if f.ndim != 2:
        raise ValidationError(f"flux must be 2-D (spectrum, channel), got shape {f.shape}")
    n = f.shape[1]
    if kernel.ndim != 2 or kernel.shape[1] != n:
        raise ValidationError(
            f"kernel shape {kernel.shape} does not match the {n} channels of flux (expected (n_out, {n})); "
            "build the kernel from the same channel axis"
        )
    K = sp.csr_matrix(kernel)
    if ivar is None:
        return np.ascontiguousarray((K @ f.T).T), None
    iv = np.asarray(ivar, dtype=float)
    if iv.shape != f.shape:
        raise ValidationError(f"ivar shape {iv.shape} does not match flux shape {f.shape}")
    mif = finite_number("max_invalid_fraction", max_invalid_fraction)
    if not 0 <= mif < 1:
        raise ValidationError(f"max_invalid_fraction must be in [0, 1), got {max_invalid_fraction!r}")
    with np.errstate(divide="ignore", invalid="ignore"):
        good = (iv > 0) & np.isfinite(f)
        var = np.where(good, 1.0 / np.where(good, iv, 1.0), 0.0)
    fm = np.where(good, f, 0.0)
    num = (K @ fm.T).T
    if good.all():
        return np.ascontiguousarray(num), _inverse((K.power(2) @ var.T).T, np.ones(num.shape, bool))
    w = np.asarray(K.sum(axis=1)).ravel()[None, :]
    u = (K @ (~good).astype(float).T).T
    valid = (u <= mif * w) & (w > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(valid, w / np.where(valid, w - u, 1.0), 0.0)
    out = np.where(valid, num * scale, 0.0)
    v_out = (K.power(2) @ var.T).T * scale**2
    return np.ascontiguousarray(out), _inverse(v_out, valid)


def kernel_half_width(kernel: sp.spmatrix) -> int:
    """Largest distance, in channels, between an output channel and an input it draws on.

    A block of output channels ``[s, e)`` needs the inputs ``[s - h, e + h)``
    (clipped to the axis) and nothing else, ``h`` being this half-width.

    Examples
    --------
    >>> kernel_half_width(lsf_matrix(np.arange(50.0), 2.0, truncate=4.0))  # 4 sigma of 2 channels
    8
    >>> kernel_half_width(lsf_matrix(np.arange(5.0), 0.0))
    0
    """
    K = sp.csr_matrix(kernel)
    K.sort_indices()
    rows = np.flatnonzero(np.diff(K.indptr) > 0)
    if rows.size == 0:
        return 0
    first = K.indices[K.indptr[rows]]
    last = K.indices[K.indptr[rows + 1] - 1]
    return int(max(np.max(rows - first), np.max(last - rows), 0))


def kernel_rows(kernel: sp.spmatrix, start: int, stop: int, window_start: int, window_stop: int) -> sp.csr_matrix:
    """Rows ``[start, stop)`` of an LSF operator, restricted to input channels ``[window_start, window_stop)``.

    Every non-zero of those rows must lie inside the window (take the window
    ``[start - h, stop + h)`` with ``h`` from :func:`kernel_half_width`).
    The values, and their order within each row, are those of the full
    operator, so :func:`convolve_spectra` on the window gives bit for bit the
    same outputs as on the whole axis.

    Examples
    --------
    >>> K = lsf_matrix(np.arange(20.0), 1.0)
    >>> h = kernel_half_width(K)
    >>> part = kernel_rows(K, 8, 12, 8 - h, 12 + h)
    >>> part.shape == (4, 4 + 2 * h), bool(np.array_equal(part.toarray(), K[8:12, 8 - h:12 + h].toarray()))
    (True, True)
    """
    K = sp.csr_matrix(kernel)
    K.sort_indices()
    lo, hi = K.indptr[start], K.indptr[stop]
    indices = K.indices[lo:hi]
    if indices.size and (indices.min() < window_start or indices.max() >= window_stop):
        raise ValidationError(
            f"rows {start}..{stop - 1} of the LSF operator reach channels {int(indices.min())}..{int(indices.max())},"
            f" outside the window {window_start}..{window_stop - 1}; widen the window by the kernel half-width"
        )
    return sp.csr_matrix(
        (K.data[lo:hi], indices - window_start, K.indptr[start : stop + 1] - lo),
        shape=(stop - start, window_stop - window_start),
    )


def _inverse(v: np.ndarray, valid: np.ndarray) -> np.ndarray:
    ok = valid & (v > 0)
    with np.errstate(divide="ignore"):
        return np.ascontiguousarray(np.where(ok, 1.0 / np.where(ok, v, 1.0), 0.0))
