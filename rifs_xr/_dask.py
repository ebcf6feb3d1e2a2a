"""The thin dask/xarray plumbing layer: block sizes and block-wise application.

Every stage of the chain is a numpy/scipy kernel applied to channel blocks
(spatial axes whole) or, for spectral work, to fibre/spaxel blocks with the
whole channel axis.  This module decides block sizes from a memory budget and
holds the few helpers that wrap kernels with :func:`xarray.apply_ufunc`.
Nothing here stores scheduler state: whatever dask scheduler is active
(threaded by default, a ``distributed.Client`` when one exists) computes.
"""

from __future__ import annotations

import math

from ._validate import positive_int
from .errors import ValidationError

__all__ = ["DEFAULT_BLOCK_BYTES", "channel_block_size", "resolve_channel_chunks"]

#: Default memory budget for one channel block of the input cube, in bytes
#: (64 MiB).  The chain holds a few blocks per worker thread at a time.
DEFAULT_BLOCK_BYTES: int = 64 * 2**20


def channel_block_size(
    n_channel: int, ny: int, nx: int, itemsize: int, *, block_bytes: int | None = None
) -> int:
    """Number of channels per block so that one block fits ``block_bytes``.

    Parameters
    ----------
    n_channel, ny, nx : int
        Cube shape.
    itemsize : int
        Bytes per value (4 for float32).
    block_bytes : int, optional
        Memory budget for one block, in bytes (default :data:`DEFAULT_BLOCK_BYTES`).

    Returns
    -------
    int
        Channels per block, between 1 and ``n_channel``.

    Raises
    ------
    ValidationError
        If the budget is smaller than one channel plane.

    Examples
    --------
    >>> channel_block_size(3000, 512, 512, 4, block_bytes=64 * 2**20)
    64
    """
    budget = DEFAULT_BLOCK_BYTES if block_bytes is None else block_bytes
    if isinstance(budget, bool) or not isinstance(budget, (int, float)) or not budget > 0:
        raise ValidationError(f"block_bytes must be a positive number of bytes, got {block_bytes!r}")
    plane = ny * nx * itemsize
    if budget < plane:
        raise ValidationError(
            f"block_bytes={budget!r} is smaller than one channel plane ({ny} x {nx} x {itemsize} bytes"
            f" = {plane} bytes); give at least {plane} bytes"
        )
    return max(1, min(int(n_channel), int(math.floor(budget / plane))))


def resolve_channel_chunks(
    chunks: int | None, n_channel: int, ny: int, nx: int, itemsize: int, *, block_bytes: int | None = None
) -> int:
    """Channels per chunk: ``chunks`` when given (validated), else from the memory budget."""
    if chunks is None:
        return channel_block_size(n_channel, ny, nx, itemsize, block_bytes=block_bytes)
    size = positive_int("chunks", chunks)
    return min(size, int(n_channel))
