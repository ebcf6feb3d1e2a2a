"""Circle-pixel overlap weights: exact areas and the paper's subsampled rule.

All positions here are in *pixel units* of the grid: pixel ``(i, j)`` covers
``[j, j+1) x [i, i+1)`` and the first axis is ``y`` (rows).  Functions return
*patches*: for every circle a square block of ``n x n`` pixels starting at
(``row0``, ``col0``) which may extend beyond the grid; :func:`patches_to_csr`
clips them to the grid and builds the sparse (circle x pixel) matrix.

Two methods:

``"exact"``
    The analytic area of intersection of each circle with each square pixel,
    from the closed-form area of a disc below and left of a corner
    (inclusion-exclusion over the four pixel corners).  Vectorised over
    circles and pixels; the weights of one circle sum to ``pi r**2`` exactly
    (to rounding) on an unbounded grid.
``"subsample"``
    The rule of Bottrell & Hani (2022, §3.2): each pixel is split into
    ``f x f`` sub-pixels with ``f = int(100 / diameter_pixels)`` (at least 1)
    and weighted by the fraction of sub-pixel centres *strictly* inside the
    circle, evaluated with the same arithmetic as the paper's reference code
    (``sqrt(dx**2 + dy**2) < r f`` in sub-pixel units).

No Python loop runs over circles or pixels; circles are only processed in
batches to bound memory, and grouped by sub-sampling factor for the
subsampled rule.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = [
    "disc_quadrant_area",
    "circle_pixel_patches",
    "patches_to_csr",
    "subsample_factor",
    "OVERLAP_METHODS",
]

OVERLAP_METHODS = ("exact", "subsample")

#: Maximum number of sub-pixel tests held in memory at once (subsample rule).
_SUBSAMPLE_BATCH_ELEMENTS = 2**24


def _chord_primitive(x: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Antiderivative of sqrt(r^2 - x^2) for |x| <= r."""
    s = np.sqrt(np.maximum(radius * radius - x * x, 0.0))
    ratio = np.clip(x / radius, -1.0, 1.0)
    return 0.5 * (x * s + radius * radius * np.arcsin(ratio))


def disc_quadrant_area(a: np.ndarray, b: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Area of the disc of ``radius`` centred at 0 with ``x < a`` and ``y < b``.

    Parameters
    ----------
    a, b : array_like
        Corner coordinates (broadcastable), in the same length units as ``radius``.
    radius : array_like
        Disc radius (> 0).

    Examples
    --------
    >>> float(disc_quadrant_area(0.0, 0.0, 1.0)) == np.pi / 4
    True
    >>> float(disc_quadrant_area(5.0, 5.0, 2.0)) == np.pi * 4
    True
    """
    radius = np.asarray(radius, dtype=float)
    a = np.clip(np.asarray(a, dtype=float), -radius, radius)
    b = np.clip(np.asarray(b, dtype=float), -radius, radius)
    half_disc_left = 2.0 * _chord_primitive(a, radius) + 0.5 * np.pi * radius * radius

    def above(c: np.ndarray) -> np.ndarray:
        # area of the disc with x < a and y > c, for c >= 0
        xc = np.sqrt(np.maximum(radius * radius - c * c, 0.0))
        upper = np.clip(a, -xc, xc)
        return (_chord_primitive(upper, radius) - _chord_primitive(-xc, radius)) - c * (upper + xc)

    return np.where(b >= 0, half_disc_left - above(np.abs(b)), above(np.abs(b)))


def subsample_factor(diameter_pixels: np.ndarray) -> np.ndarray:
    """The paper's sub-sampling factor ``f = int(100 / diameter_pixels)``, at least 1.

    Examples
    --------
    >>> subsample_factor(np.array([6.1, 150.0, 33.4]))
    array([16,  1,  2])
    """
    f = (100.0 / np.asarray(diameter_pixels, dtype=float)).astype(int)
    return np.maximum(f, 1)


def _patch_size(radius: np.ndarray) -> int:
    return int(np.ceil(2.0 * float(np.max(radius)))) + 2


def circle_pixel_patches(
    x: np.ndarray, y: np.ndarray, radius: np.ndarray, *, method: str = "exact"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Overlap weights of circles with the pixels around them (unclipped).

    Parameters
    ----------
    x, y : array_like, shape (n,)
        Circle centres in pixel units (x along columns, y along rows).
    radius : array_like, shape (n,) or scalar
        Circle radii in pixels (> 0).
    method : {"exact", "subsample"}
        Exact overlap areas, or the paper's subsampled rule.

    Returns
    -------
    row0, col0 : ndarray of int, shape (n,)
        Row and column of the first pixel of each patch (may be negative).
    patches : ndarray, shape (n, m, m)
        Weight of each pixel of the patch, in pixel areas (1 = fully covered).

    Examples
    --------
    >>> r0, c0, w = circle_pixel_patches([5.0], [5.0], [2.0])
    >>> round(float(w.sum()), 12) == round(np.pi * 4, 12)
    True
    """
    x = np.atleast_1d(np.asarray(x, dtype=float))
    y = np.atleast_1d(np.asarray(y, dtype=float))
    radius = np.broadcast_to(np.asarray(radius, dtype=float), x.shape).copy()
    size = _patch_size(radius)
    col0 = np.floor(x - radius).astype(np.int64)
    row0 = np.floor(y - radius).astype(np.int64)
    if method == "exact":
        offsets = np.arange(size + 1, dtype=float)
        ex = (col0[:, None] + offsets[None, :]) - x[:, None]  # (n, m+1) column edges relative to centre
        ey = (row0[:, None] + offsets[None, :]) - y[:, None]
        q = disc_quadrant_area(ex[:, None, :], ey[:, :, None], radius[:, None, None])  # (n, m+1, m+1) [y, x]
        patches = q[:, 1:, 1:] - q[:, :-1, 1:] - q[:, 1:, :-1] + q[:, :-1, :-1]
        np.clip(patches, 0.0, 1.0, out=patches)
        return row0, col0, patches
    if method == "subsample":
        return row0, col0, _subsample_patches(x, y, radius, row0, col0, size)
    raise ValueError(f"method must be one of {OVERLAP_METHODS}, got {method!r}")


def _subsample_patches(
    x: np.ndarray, y: np.ndarray, radius: np.ndarray, row0: np.ndarray, col0: np.ndarray, size: int
) -> np.ndarray:
    patches = np.zeros((x.size, size, size))
    factor = subsample_factor(2.0 * radius)
    for f in np.unique(factor):  # a handful of groups (one for equal cores)
        members = np.flatnonzero(factor == f)
        sub = np.arange(size * f)
        per_circle = (size * f) ** 2
        batch = max(1, _SUBSAMPLE_BATCH_ELEMENTS // per_circle)
        for start in range(0, members.size, batch):
            idx = members[start : start + batch]
            # sub-pixel centre offsets from the circle centre, in sub-pixel units (paper's arithmetic)
            dx = (sub[None, :] + col0[idx, None] * f + 0.5) - x[idx, None] * f
            dy = (sub[None, :] + row0[idx, None] * f + 0.5) - y[idx, None] * f
            inside = np.sqrt(dx[:, None, :] ** 2 + dy[:, :, None] ** 2) < (radius[idx] * f)[:, None, None]
            counts = inside.reshape(idx.size, size, f, size, f).sum(axis=(2, 4))
            patches[idx] = counts / float(f * f)
    return patches


def patches_to_csr(
    row0: np.ndarray, col0: np.ndarray, patches: np.ndarray, shape: tuple[int, int]
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Clip patches to a ``(ny, nx)`` grid and assemble a CSR matrix.

    Parameters
    ----------
    row0, col0 : ndarray of int, shape (n,)
        First row/column of each patch on the grid.
    patches : ndarray, shape (n, m, k)
        Patch weights.
    shape : (ny, nx)
        Grid shape.

    Returns
    -------
    matrix : scipy.sparse.csr_matrix, shape (n, ny * nx)
        Weights of each circle on the flattened grid (row-major, ``i * nx + j``).
    inside_sum : ndarray, shape (n,)
        Sum of each circle's weights that fall on the grid.

    Examples
    --------
    >>> r0, c0, w = circle_pixel_patches([0.0], [1.0], [1.0])
    >>> m, inside = patches_to_csr(r0, c0, w, (2, 2))
    >>> bool(np.isclose(inside[0], np.pi / 2))  # half the disc lies on the grid
    True
    """
    ny, nx = shape
    n, m, k = patches.shape
    rows = row0[:, None, None] + np.arange(m)[None, :, None]
    cols = col0[:, None, None] + np.arange(k)[None, None, :]
    valid = (rows >= 0) & (rows < ny) & (cols >= 0) & (cols < nx) & (patches != 0)
    pixel = (np.broadcast_to(rows, patches.shape) * nx + np.broadcast_to(cols, patches.shape))[valid]
    values = patches[valid]
    # Each patch, read in C order, visits distinct grid pixels in ascending flat index (rows, then
    # columns, both increasing), so the kept entries already form canonical CSR rows.
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(valid.reshape(n, -1).sum(axis=1), out=indptr[1:])
    index_dtype = np.int32 if max(ny * nx, int(indptr[-1])) < 2**31 else np.int64
    matrix = sp.csr_matrix(
        (values, pixel.astype(index_dtype, copy=False), indptr.astype(index_dtype, copy=False)), shape=(n, ny * nx)
    )
    matrix.has_canonical_format = True
    inside = np.asarray(matrix.sum(axis=1)).ravel()
    return matrix, inside
