"""Block sizes from a memory budget, and the chunk layouts the plumbing maps over (``docs/architecture.md`` §2).

The budget (:data:`DEFAULT_BLOCK_BYTES`, overridable by the dask configuration
key :data:`BLOCK_BYTES_CONFIG`) decides how many channels one task handles;
stored chunks are read whole (:func:`aligned_channel_block`); numpy arrays
become dask arrays of views (:func:`numpy_to_dask`).  Re-exported by
:mod:`rifs_xr._plumbing`, the one module the stages import.
"""

from __future__ import annotations

import math
import os
import sys
import uuid
from collections.abc import Sequence
from typing import Any

import dask
import dask.array as da
import numpy as np
from dask.utils import parse_bytes

from ._validate import positive_int
from .errors import ValidationError

__all__ = [
    "DEFAULT_BLOCK_BYTES",
    "BLOCK_BYTES_CONFIG",
    "default_block_bytes",
    "parse_block_bytes",
    "channel_block_size",
    "resolve_channel_chunks",
    "aligned_channel_block",
    "regular_chunks",
    "balanced_block",
    "split_for_threads",
    "merge_short_chunks",
    "merge_chunks_upto",
    "rechunk",
    "numpy_to_dask",
]

#: Default memory budget for one channel block of the input cube, in bytes
#: (64 MiB).  The chain holds a few blocks per worker thread at a time.
DEFAULT_BLOCK_BYTES: int = 64 * 2**20

#: Dask configuration key that overrides :data:`DEFAULT_BLOCK_BYTES` for the
#: whole session (``dask.config.set({"rifs_xr.block_bytes": "32 MiB"})``, or
#: the environment variable ``DASK_RIFS_XR__BLOCK_BYTES``).
BLOCK_BYTES_CONFIG: str = "rifs_xr.block_bytes"


def parse_block_bytes(value: Any, name: str = "block_bytes") -> int:
    """A memory budget in bytes from a number or a string such as ``"64 MiB"``.

    Parameters
    ----------
    value : int, float or str
        Bytes (> 0), or a size string understood by :func:`dask.utils.parse_bytes`.
    name : str
        Argument name for error messages.

    Returns
    -------
    int
        The budget in bytes.

    Raises
    ------
    ValidationError
        If ``value`` is not a positive size.

    Examples
    --------
    >>> parse_block_bytes("64 MiB"), parse_block_bytes(1e6)
    (67108864, 1000000)
    """
    if isinstance(value, str):
        try:
            parsed = parse_bytes(value)
        except (ValueError, TypeError):
            raise ValidationError(
                f"{name}={value!r} is not a size; give bytes as a number or a string such as '64 MiB'"
            ) from None
        value = parsed
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not value > 0:
        raise ValidationError(f"{name} must be a positive number of bytes (or e.g. '64 MiB'), got {value!r}")
    if not math.isfinite(float(value)):
        raise ValidationError(f"{name} must be a finite number of bytes, got {value!r}")
    return int(value)


def default_block_bytes() -> int:
    """The session's default channel-block budget, in bytes.

    :data:`DEFAULT_BLOCK_BYTES` (64 MiB) unless the dask configuration key
    :data:`BLOCK_BYTES_CONFIG` (``"rifs_xr.block_bytes"``) is set.

    Examples
    --------
    >>> import dask
    >>> default_block_bytes() == DEFAULT_BLOCK_BYTES
    True
    >>> with dask.config.set({"rifs_xr.block_bytes": "16 MiB"}):
    ...     default_block_bytes()
    16777216
    """
    value = dask.config.get(BLOCK_BYTES_CONFIG, None)
    if value is None:
        return DEFAULT_BLOCK_BYTES
    return parse_block_bytes(value, name=f"the dask config value {BLOCK_BYTES_CONFIG!r}")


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
    block_bytes : int or str, optional
        Memory budget for one block, in bytes or as a string such as
        ``"64 MiB"`` (default :func:`default_block_bytes`: 64 MiB unless the
        dask config key ``"rifs_xr.block_bytes"`` says otherwise).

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
    >>> channel_block_size(3000, 512, 512, 4, block_bytes="16 MiB")
    16
    """
    budget = default_block_bytes() if block_bytes is None else parse_block_bytes(block_bytes)
    plane = ny * nx * itemsize
    if budget < plane:
        raise ValidationError(
            f"block_bytes={budget!r} is smaller than one channel plane ({ny} x {nx} x {itemsize} bytes"
            f" = {plane} bytes); give at least {plane} bytes"
        )
    return max(1, min(int(n_channel), int(math.floor(budget / plane))))


def balanced_block(n: int, budget: int) -> int:
    """The length of as few equal blocks of at most ``budget`` items as cover ``n``: ``ceil(n / ceil(n / budget))``.

    Examples
    --------
    >>> balanced_block(250, 186), balanced_block(3000, 64), balanced_block(5, 10)
    (125, 64, 5)
    """
    n, budget = int(n), max(1, int(budget))
    return max(1, math.ceil(n / math.ceil(n / budget))) if n else 1


def resolve_channel_chunks(
    chunks: int | None, n_channel: int, ny: int, nx: int, itemsize: int, *, block_bytes: int | None = None
) -> int:
    """Channels per chunk: ``chunks`` when given (validated), else from the memory budget, balanced.

    From the budget, the blocks are as many as the budget needs and of equal
    length (``ceil(n / ceil(n / budget))``): 250 channels at a budget of
    186 make two blocks of 125, not 186 + 64, so that two threads share the
    work evenly.

    Examples
    --------
    >>> resolve_channel_chunks(None, 3000, 512, 512, 4), resolve_channel_chunks(10, 5, 4, 4, 8)
    (64, 5)
    >>> resolve_channel_chunks(None, 250, 300, 300, 4)  # budget 186 channels: two blocks of 125
    125
    """
    if chunks is None:
        return balanced_block(n_channel, channel_block_size(n_channel, ny, nx, itemsize, block_bytes=block_bytes))
    size = positive_int("chunks", chunks)
    return min(size, int(n_channel))


def rechunk(array: da.Array, chunks: Any) -> da.Array:
    """``array.rechunk(chunks)``, choosing dask's ``"tasks"`` method without importing ``distributed``.

    :meth:`dask.array.Array.rechunk` asks ``distributed`` for a default client
    to choose between its ``"tasks"`` and ``"p2p"`` methods, which imports
    ``distributed`` (about 0.3 s) on the first real rechunk of a process.
    No client can exist while ``distributed`` has not been imported, and then
    dask's own choice is ``"tasks"``: this helper makes that choice itself.
    With ``distributed`` imported, or the dask config key
    ``"array.rechunk.method"`` set, dask decides as usual.  The result is the
    same graph either way.

    Examples
    --------
    >>> x = da.ones((6, 4), chunks=(2, 4))
    >>> rechunk(x, {0: 3}).chunks
    ((3, 3), (4,))
    """
    method = None
    if "distributed" not in sys.modules and dask.config.get("array.rechunk.method", None) is None:
        method = "tasks"
    return array.rechunk(chunks, method=method)


def numpy_to_dask(array: np.ndarray, chunks: Any) -> da.Array:
    """A dask array over the blocks of an in-memory numpy array: views, no copy, no hashing of the data.

    :func:`dask.array.from_array` copies a numpy array and hashes all of its
    bytes for the graph's name (about 0.1 s for a 90 MB cube); here each
    block is a view of ``array`` and the name is unique (``uuid4``).  The
    caller's array is therefore shared, as :class:`xarray.DataArray` shares
    it: modifying it in place before computing changes the result.

    Parameters
    ----------
    array : numpy.ndarray
        The data (any shape).
    chunks : int, tuple or dict
        Chunks as :func:`dask.array.core.normalize_chunks` understands them
        (``-1`` = whole axis).

    Examples
    --------
    >>> x = np.arange(10.0)
    >>> d = numpy_to_dask(x, 4)
    >>> d.chunks, float(d.sum().compute()), np.shares_memory(dict(d.__dask_graph__())[(d.name, 1)], x)
    (((4, 4, 2),), 45.0, True)
    """
    array = np.asarray(array)
    chunks = da.core.normalize_chunks(chunks, array.shape, dtype=array.dtype)
    name = f"numpy-{uuid.uuid4().hex}"
    slices = da.core.slices_from_chunks(chunks)
    keys = [(name, *index) for index in np.ndindex(*[len(c) for c in chunks])]
    graph = {key: array[slc] for key, slc in zip(keys, slices)}
    return da.Array(graph, name, chunks, meta=array[(slice(0, 0),) * array.ndim], dtype=array.dtype)


def aligned_channel_block(stored: Sequence[int], budget_channels: int) -> int:
    """Channels per block for a source stored in channel chunks ``stored``: whole stored chunks per block.

    A block that cuts a stored (compressed) chunk makes two blocks decode it
    -- reading a Zarr store chunked 100 channels deep by 64-channel blocks
    decodes most chunks twice.  When the stored chunks are regular (all
    equal but the last) of depth ``s``, the block is ``k * s`` with the
    largest ``k >= 1`` that fits ``budget_channels`` (``s`` itself when one
    stored chunk exceeds the budget: it is decoded whole anyway).  Irregular
    chunkings, and a source in one chunk (an in-memory array), keep the
    budget.

    Parameters
    ----------
    stored : sequence of int
        The source's chunk sizes along ``channel``.
    budget_channels : int
        Channels per block from the memory budget (:func:`channel_block_size`).

    Returns
    -------
    int
        Channels per block (at most the axis length).

    Examples
    --------
    >>> aligned_channel_block((100, 100, 100, 50), 64), aligned_channel_block((20,) * 10, 64)
    (100, 60)
    >>> aligned_channel_block((5, 7, 3), 64), aligned_channel_block((350,), 64), aligned_channel_block((9, 9, 9), 64)
    (15, 64, 27)
    """
    stored = tuple(int(c) for c in stored)
    total = sum(stored)
    if not regular_chunks(stored):
        return min(int(budget_channels), total)
    depth = stored[0]
    return min(total, depth * max(1, int(budget_channels) // depth))


def regular_chunks(stored: Sequence[int]) -> bool:
    """Whether a chunking is regular: more than one chunk, all of one depth but a shorter (or equal) last one.

    Examples
    --------
    >>> regular_chunks((100, 100, 50)), regular_chunks((350,)), regular_chunks((5, 7, 3))
    (True, False, False)
    """
    stored = tuple(int(c) for c in stored)
    depth = stored[0]
    return len(stored) > 1 and all(c == depth for c in stored[:-1]) and stored[-1] <= depth


def split_for_threads(n: int, size: int, *, minimum: int = 64) -> int:
    """Block length ``<= size`` that gives every thread of the local scheduler a block of ``n`` items.

    ``min(size, max(minimum, ceil(n / threads)))`` with ``threads`` the dask
    config ``num_workers`` or the number of cores: an axis that fits one
    block by the memory budget is still split between the threads, never
    into blocks shorter than ``minimum`` (their overhead would dominate).
    Block sizes do not change results (every stage is per channel).

    Examples
    --------
    >>> with dask.config.set(num_workers=2):
    ...     split_for_threads(300, 359), split_for_threads(6732, 359), split_for_threads(7, 3)
    (150, 359, 3)
    """
    threads = dask.config.get("num_workers", None) or os.cpu_count() or 1
    return max(1, min(int(size), max(int(minimum), math.ceil(int(n) / int(threads)))))


def merge_short_chunks(chunks: tuple[int, ...], minimum: int) -> tuple[int, ...]:
    """Merge neighbouring chunks until every chunk has at least ``minimum`` elements (or there is one).

    Examples
    --------
    >>> merge_short_chunks((5, 2, 5, 1), 3)
    (5, 8)
    """
    merged: list[int] = []
    for size in chunks:
        if merged and merged[-1] < minimum:
            merged[-1] += size
        else:
            merged.append(size)
    if len(merged) > 1 and merged[-1] < minimum:
        last = merged.pop()
        merged[-1] += last
    return tuple(merged)


def merge_chunks_upto(chunks: tuple[int, ...], limit: int) -> tuple[int, ...]:
    """Merge neighbouring chunks while the merged chunk stays within ``limit`` elements (boundaries kept).

    A coarsening of ``chunks`` (every new boundary is an old one), so a
    :func:`dask.array.rechunk` to it only concatenates neighbours; a chunk
    already longer than ``limit`` stays as it is.

    Examples
    --------
    >>> merge_chunks_upto((20, 20, 20, 50, 10, 10), 60)
    (60, 60, 10)
    """
    merged: list[int] = []
    for size in chunks:
        if merged and merged[-1] + size <= limit:
            merged[-1] += size
        else:
            merged.append(size)
    return tuple(merged)

