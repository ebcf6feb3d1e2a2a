"""The thin dask/xarray plumbing layer: block sizes and the few ways kernels are mapped over blocks.

Every stage of the chain is a numpy/scipy kernel (``rifs_xr/kernels/``)
applied block by block (``docs/architecture.md`` §2).  The ways a kernel is
mapped are the functions of this module, and only these:

:func:`map_channel_blocks`
    channel blocks in, channel blocks out, the other axes whole (per-block
    operators: fibres, seeing, reconstruction); :func:`planes_to_rows` is
    its cube-to-rows case.
:func:`map_aligned_blocks`
    matching blocks of arrays whose dims are subsets of one grid (e.g. RSS
    ``(fibre, channel)`` blocks with their per-fibre and per-channel
    vectors; spatial maps), elementwise work such as the noise.
:func:`map_banded_channel_blocks`
    channel blocks extended by a half-width from their neighbours (a banded
    operator along the channel axis: the LSF); bit for bit the whole-axis
    product.
:func:`reduce_channel_blocks`
    per-channel-block partial sums added over blocks (moments), one pass.
:func:`map_spaxel_blocks`
    spaxel blocks with the whole channel axis in, maps out (per-spaxel fits
    along the channel axis: Gauss–Hermite kinematics).

It also decides block sizes from a memory budget.  numpy-backed inputs are
computed at once by the same kernels.  Nothing here stores scheduler state:
whatever dask scheduler is active (threaded by default, a
``distributed.Client`` when one exists) computes.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence
from typing import Any

import dask.array as da
import numpy as np
import xarray as xr

from ._chunking import (
    BLOCK_BYTES_CONFIG,
    DEFAULT_BLOCK_BYTES,
    aligned_channel_block,
    balanced_block,
    channel_block_size,
    default_block_bytes,
    merge_chunks_upto,
    merge_short_chunks,
    numpy_to_dask,
    parse_block_bytes,
    rechunk,
    regular_chunks,
    resolve_channel_chunks,
    split_for_threads,
)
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
    "split_for_threads",
    "planes_to_rows",
    "map_channel_blocks",
    "map_aligned_blocks",
    "map_banded_channel_blocks",
    "merge_short_chunks",
    "merge_chunks_upto",
    "regular_chunks",
    "balanced_block",
    "reduce_channel_blocks",
    "map_spaxel_blocks",
    "rechunk",
    "numpy_to_dask",
]

def _unique_name(function: Callable) -> str:
    """A unique dask name for a mapped kernel: dask would otherwise hash every argument (operators, arrays)."""
    return f"{getattr(function, '__name__', 'block')}-{uuid.uuid4().hex}"


def _first_block(blocks: Any) -> Any:
    """The one block of an axis that :func:`dask.array.blockwise` passes as a (nested) list."""
    while isinstance(blocks, list):
        if len(blocks) != 1:  # pragma: no cover - planes_to_rows rechunks the plane axes whole
            raise ValidationError(f"expected one block along the plane axes, got {len(blocks)}")
        blocks = blocks[0]
    return blocks


def _call_on_channel_block(
    *blocks: Any, function: Callable, n_arrays: int, n_out: int, out_dtype: Any, **kwargs: Any
) -> np.ndarray:
    out = function(*[_first_block(b) for b in blocks[:n_arrays]], *blocks[n_arrays:], **kwargs)
    if n_out == 1:
        return out
    return np.stack([np.asarray(o).astype(out_dtype, copy=False) for o in out])


def map_channel_blocks(
    function: Callable,
    *arrays: xr.DataArray,
    per_channel: Sequence[xr.DataArray] = (),
    core_dims: tuple[str, ...],
    out_core_dims: tuple[str, ...],
    out_sizes: dict[str, int],
    n_out: int = 1,
    dtype: Any = np.float64,
    **kwargs: Any,
) -> list[xr.DataArray]:
    """Apply a per-channel-block kernel: channel blocks in (core dims whole), channel blocks out.

    Each task calls ``function(*blocks, *per_channel_blocks, **kwargs)``
    with one channel block of every array, dims ``("channel", *core_dims)``,
    as stored (the core axes are whole, one block, handed over without the
    concatenation copy of :func:`xarray.apply_ufunc`), and the matching
    blocks of the 1-D ``per_channel`` vectors; it returns one array (or
    ``n_out``) of dims ``("channel", *out_core_dims)``.  The fibre operator
    (planes to rows), the seeing (planes to planes) and the reconstruction
    (rows to planes) are this.  Large ``kwargs`` (a sparse operator) enter
    the graph once.  The channel chunks are those of the first dask-backed
    array; numpy-backed arrays are computed at once.

    Returns
    -------
    list of xarray.DataArray
        ``n_out`` arrays, dims ``("channel", *out_core_dims)`` (no coords).

    Examples
    --------
    >>> cube = xr.DataArray(np.ones((5, 3, 4)), dims=("channel", "y", "x")).chunk({"channel": 2})
    >>> (rows,) = map_channel_blocks(lambda b: b.sum(axis=(1, 2))[:, None], cube, core_dims=("y", "x"),
    ...                              out_core_dims=("row",), out_sizes={"row": 1})
    >>> rows.chunks, float(rows.sum())
    (((2, 2, 1), (1,)), 60.0)
    """
    datas = [a.transpose("channel", *core_dims).data for a in arrays]
    out_dims = ("channel",) + tuple(out_core_dims)
    lazy = [_is_lazy(d) for d in datas]
    if not any(lazy):
        outputs = function(*[np.asarray(d) for d in datas], *[np.asarray(p.values) for p in per_channel], **kwargs)
        outputs = [outputs] if n_out == 1 else outputs
        return [xr.DataArray(np.asarray(o, dtype=dtype), dims=out_dims) for o in outputs]
    lead = lazy.index(True)
    datas[lead] = rechunk(datas[lead], {k: -1 for k in range(1, len(core_dims) + 1)})
    blocks = (datas[lead].chunks[0],)
    whole = tuple(-1 for _ in core_dims)
    in_index = ("c",) + tuple(f"in_{d}" for d in core_dims)
    args: list[Any] = []
    for k, d in enumerate(datas):
        if k != lead:
            d = rechunk(d, blocks + whole) if lazy[k] else numpy_to_dask(d, blocks + whole)
        args += [d, in_index]
    for values in per_channel:
        column = values.data if _is_lazy(values.data) else numpy_to_dask(values.values, -1)
        args += [rechunk(column, blocks), ("c",)]
    out_index = ("c",) + tuple(f"out_{d}" for d in out_core_dims)
    new_axes = {f"out_{d}": int(out_sizes[d]) for d in out_core_dims}
    if n_out != 1:
        out_index, new_axes = ("stack",) + out_index, {"stack": int(n_out), **new_axes}
    result = da.blockwise(
        _call_on_channel_block, out_index, *args, name=_unique_name(function), new_axes=new_axes, concatenate=False, dtype=dtype,
        meta=np.empty((0,) * len(out_index), dtype=dtype), function=function, n_arrays=len(datas), n_out=n_out,
        out_dtype=dtype, **kwargs,
    )
    if n_out == 1:
        return [xr.DataArray(result, dims=out_dims)]
    return [xr.DataArray(result[k], dims=out_dims) for k in range(n_out)]


def planes_to_rows(
    function: Any,
    data: Any,
    *per_channel: Any,
    row_dim: str,
    n_rows: int,
    dtype: Any = np.float64,
    **kwargs: Any,
) -> Any:
    """Apply ``function(block, *per_channel_blocks, **kwargs) -> (n_channel, n_rows)`` to every channel block.

    ``data`` is an :class:`xarray.DataArray` with dims ``(channel, y, x)``
    (in any order); ``per_channel`` are 1-D DataArrays along ``channel``,
    passed block by block.  Each task receives its channel block of ``data``
    as stored: the spatial axes are contracted without the copy that
    :func:`xarray.apply_ufunc` makes to concatenate core dimensions
    (``concatenate=False``; the plane axes are whole, one block).  Large
    ``kwargs`` (a sparse operator) enter the graph once.  numpy-backed data
    is computed at once.

    Returns
    -------
    xarray.DataArray
        dims ``(channel, row_dim)``, chunked like ``data`` along ``channel``,
        with the attrs of ``data``.

    Examples
    --------
    >>> import xarray as xr
    >>> cube = xr.DataArray(np.ones((5, 3, 4)), dims=("channel", "y", "x")).chunk({"channel": 2})
    >>> rows = planes_to_rows(lambda b: b.sum(axis=(1, 2))[:, None], cube, row_dim="row", n_rows=1)
    >>> rows.dims, rows.chunks, float(rows.sum())
    (('channel', 'row'), ((2, 2, 1), (1,)), 60.0)
    """
    coords = {"channel": data["channel"]} if "channel" in data.coords else {}
    (rows,) = map_channel_blocks(
        function, data, per_channel=per_channel, core_dims=("y", "x"), out_core_dims=(row_dim,),
        out_sizes={row_dim: n_rows}, dtype=dtype, **kwargs,
    )
    return rows.assign_coords(coords).assign_attrs(data.attrs)


def _is_lazy(values: Any) -> bool:
    return isinstance(values, da.Array)


def _aligned_call(*blocks: np.ndarray, function: Callable, n_out: int, out_dtype: Any, **kwargs: Any) -> np.ndarray:
    outputs = function(*blocks, **kwargs)
    if len(outputs) != n_out:  # pragma: no cover - a kernel bug, not a user error
        raise ValidationError(f"the block function returned {len(outputs)} outputs, expected {n_out}")
    return np.stack([np.asarray(o).astype(out_dtype, copy=False) for o in outputs])


def map_aligned_blocks(
    function: Callable[..., Sequence[np.ndarray]],
    *arrays: xr.DataArray,
    dims: tuple[str, ...],
    n_out: int = 1,
    dtype: Any = np.float64,
    **kwargs: Any,
) -> list[xr.DataArray]:
    """Apply ``function`` to matching blocks of arrays laid on one grid of ``dims``.

    Every input's dims are a subset of ``dims`` (e.g. ``flux (fibre,
    channel)``, a per-fibre ``core_diameter (fibre,)`` and the channel
    centres ``(channel,)``); each task receives, for one block of the grid,
    every input's own block (1-D vectors stay 1-D: no broadcast copy) and
    returns ``n_out`` arrays of the block's shape.  The chunks of the grid
    are those of the first dask-backed input that has all of ``dims`` (else,
    per dim, of the first that has it); the other inputs are rechunked to
    match.  numpy-backed inputs are computed at once.

    Parameters
    ----------
    function : callable
        ``function(*blocks, **kwargs) -> sequence of n_out arrays``.
    *arrays : xarray.DataArray
        Inputs (dims subsets of ``dims``; the first must have all of them).
    dims : tuple of str
        Dims of the grid and of every output.
    n_out : int, optional
        Number of outputs (default 1).
    dtype : dtype, optional
        dtype of the outputs.

    Returns
    -------
    list of xarray.DataArray
        ``n_out`` arrays with ``dims``, chunked like the grid (no coords).

    Examples
    --------
    >>> f = xr.DataArray(np.ones((3, 4)), dims=("fibre", "channel")).chunk({"channel": 2})
    >>> w = xr.DataArray(np.arange(4.0), dims="channel")
    >>> (out,) = map_aligned_blocks(lambda a, b: [a * b], f, w, dims=("fibre", "channel"))
    >>> out.chunks, out.values[0].tolist()
    (((3,), (2, 2)), [0.0, 1.0, 2.0, 3.0])
    """
    first = arrays[0].transpose(*dims)
    lazy = [a for a in arrays if _is_lazy(a.data)]
    if not lazy:
        outputs = function(*[np.asarray(a.transpose(*[d for d in dims if d in a.dims]).values) for a in arrays],
                           **kwargs)
        return [xr.DataArray(np.asarray(o).astype(dtype, copy=False), dims=dims) for o in outputs]
    sizes = dict(first.sizes)
    # chunks of the grid: the first dask input with all of dims, else per dim the first that has it
    ordered = sorted(lazy, key=lambda a: set(a.dims) != set(dims))
    chunks = {d: next((dict(zip(a.dims, a.chunks))[d] for a in ordered if d in a.dims), (sizes[d],)) for d in dims}
    index = "".join(chr(ord("a") + k) for k in range(len(dims)))
    args: list[Any] = []
    for a in arrays:
        own = [d for d in dims if d in a.dims]
        data = a.transpose(*own).data
        data = data if _is_lazy(data) else numpy_to_dask(data, tuple(sizes[d] for d in own))
        args += [rechunk(data, tuple(chunks[d] for d in own)), "".join(index[dims.index(d)] for d in own)]
    stacked = da.blockwise(
        _aligned_call, "z" + index, *args, name=_unique_name(function), new_axes={"z": int(n_out)}, dtype=dtype,
        meta=np.empty((0,) * (len(dims) + 1), dtype=dtype), function=function, n_out=n_out, out_dtype=dtype,
        **kwargs,
    )
    return [xr.DataArray(stacked[k], dims=dims) for k in range(n_out)]


def _banded_call(
    *blocks: np.ndarray, block_id: tuple[int, ...], function: Callable, edges: np.ndarray, half: int, n: int,
    n_blocks: int, out_dtype: Any, **kwargs: Any,
) -> np.ndarray:
    k = block_id[-1]  # (new stacking axis, row block, channel block)
    start, stop = int(edges[k]), int(edges[k + 1])
    window = (max(0, start - half), min(n, stop + half)) if n_blocks > 1 else (0, n)
    outputs = function(*blocks, start=start, stop=stop, window_start=window[0], window_stop=window[1], **kwargs)
    return np.stack([np.asarray(o) for o in outputs]).astype(out_dtype, copy=False)


def map_banded_channel_blocks(
    function: Callable[..., Sequence[np.ndarray]],
    *arrays: xr.DataArray,
    half_width: int,
    n_out: int = 1,
    dtype: Any = np.float64,
    **kwargs: Any,
) -> list[xr.DataArray]:
    """Apply a banded operator along ``channel``: each channel block with ``half_width`` channels of its neighbours.

    A banded operator (output channel ``i`` draws on inputs ``i - h .. i + h``)
    needs, for output channels ``[s, e)``, only the inputs ``[s - h, e + h)``
    (clipped to the axis).  Blocks are extended by ``h`` channels from their
    neighbours (:func:`dask.array.overlap.overlap`; blocks shorter than ``h``
    are first merged, :func:`merge_short_chunks`) and each task calls
    ``function(*windows, start=s, stop=e, window_start=ws, window_stop=we,
    **kwargs)``, which returns ``n_out`` arrays of the output block
    ``(rows, e - s)``.  An output block waits only for its neighbours,
    never for the whole axis; numpy-backed inputs are one block
    (``start = window_start = 0``, ``stop = window_stop = n``).

    Parameters
    ----------
    function : callable
        The per-block kernel (see above).
    *arrays : xarray.DataArray
        Inputs with dims ``(row_dim, "channel")`` in that order, same shape.
    half_width : int
        The operator's half-width ``h`` in channels (>= 0).
    n_out : int, optional
        Number of outputs of ``function``.
    dtype : dtype, optional
        dtype of the outputs.

    Returns
    -------
    list of xarray.DataArray
        ``n_out`` arrays with the dims of the inputs; chunked like the first
        input along the rows and along ``channel`` (short chunks merged).

    Examples
    --------
    >>> x = xr.DataArray(np.arange(12.0)[None], dims=("row", "channel")).chunk({"channel": 4})
    >>> def diff(w, *, start, stop, window_start, window_stop):
    ...     full = np.pad(w, ((0, 0), (1, 1)), mode="edge")  # neighbour on either side
    ...     i = np.arange(start, stop) - window_start + 1
    ...     return [full[:, i + 1] - full[:, i - 1]]
    >>> (out,) = map_banded_channel_blocks(diff, x, half_width=1)
    >>> out.values.tolist()
    [[1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 1.0]]
    """
    dims = arrays[0].dims
    n = arrays[0].sizes["channel"]
    half = int(half_width)
    datas = [a.data for a in arrays]
    if not any(_is_lazy(d) for d in datas):
        outputs = function(*[np.asarray(d) for d in datas], start=0, stop=n, window_start=0, window_stop=n, **kwargs)
        return [xr.DataArray(np.asarray(o).astype(dtype, copy=False), dims=dims) for o in outputs]
    datas = [d if _is_lazy(d) else numpy_to_dask(d, (-1, -1)) for d in datas]
    work = merge_short_chunks(datas[0].chunks[1], max(half, 1))
    datas = [rechunk(d, (datas[0].chunks[0], work)) for d in datas]
    if half > 0 and len(work) > 1:
        datas = [da.overlap.overlap(d, depth={0: 0, 1: half}, boundary="none") for d in datas]
    stacked = da.map_blocks(
        _banded_call, *datas, name=_unique_name(function), new_axis=0, chunks=((n_out,), datas[0].chunks[0], work),
        dtype=dtype, meta=np.empty((0, 0, 0), dtype), function=function, edges=np.cumsum((0,) + work),
        half=half, n=n, n_blocks=len(work), out_dtype=dtype, **kwargs,
    )
    return [xr.DataArray(stacked[k], dims=dims) for k in range(n_out)]


def _partial_sums(block: np.ndarray, *per_channel: np.ndarray, function: Callable, **kwargs: Any) -> np.ndarray:
    return np.asarray(function(block, *per_channel, **kwargs))[:, None]


def reduce_channel_blocks(
    function: Callable[..., np.ndarray],
    data: xr.DataArray,
    *per_channel: xr.DataArray,
    n_out: int,
    **kwargs: Any,
) -> tuple[xr.DataArray, ...]:
    """Sums over ``channel`` in one pass: ``function`` reduces each channel block, the partial sums are added.

    ``function(block, *per_channel_blocks, **kwargs)`` receives a block
    ``(channel, *rest)`` and the matching blocks of the 1-D ``per_channel``
    vectors and returns ``n_out`` sums over its channels, shape ``(n_out,
    *rest)``, float64.  For dask-backed data every block is reduced by one
    task (read once, freed at once: separate reductions would hold every
    block until all had seen it); numpy-backed inputs are one block.

    Returns
    -------
    tuple of xarray.DataArray
        ``n_out`` arrays with the non-channel dims of ``data`` (and its
        coordinates that do not lie along ``channel``).

    Examples
    --------
    >>> m = xr.DataArray(np.ones((5, 2)), dims=("channel", "x")).chunk({"channel": 2})
    >>> w = xr.DataArray(np.arange(5.0), dims="channel")
    >>> s0, s1 = reduce_channel_blocks(lambda b, v: np.stack([b.sum(0), (b * v[:, None]).sum(0)]), m, w, n_out=2)
    >>> s0.values.tolist(), s1.values.tolist()
    ([5.0, 5.0], [10.0, 10.0])
    """
    rest = [d for d in data.dims if d != "channel"]
    array = data.transpose("channel", *rest).data
    coords = {k: c for k, c in data.coords.items() if "channel" not in c.dims}
    if not _is_lazy(array) and not any(_is_lazy(p.data) for p in per_channel):
        totals = np.asarray(function(np.asarray(array), *[np.asarray(p.values) for p in per_channel], **kwargs))
    else:
        if not _is_lazy(array):
            array = numpy_to_dask(array, (-1,) * array.ndim)
        blocks = (array.chunks[0],)
        extra: list[Any] = []
        for p in per_channel:
            column = rechunk(p.data, blocks) if _is_lazy(p.data) else numpy_to_dask(p.values, blocks)
            extra += [column, (0,)]
        index = tuple(range(1, array.ndim))
        parts = da.blockwise(
            _partial_sums, (-1, 0) + index, array, (0,) + index, *extra, name=_unique_name(function),
            new_axes={-1: int(n_out)},
            adjust_chunks={0: 1}, dtype=np.float64, meta=np.empty((0,) * (array.ndim + 1)), function=function,
            **kwargs,
        )
        totals = parts.sum(axis=1)
    return tuple(xr.DataArray(totals[i], dims=rest, coords=coords) for i in range(n_out))


def _spaxel_call(*blocks: np.ndarray, function: Callable, n_arrays: int, n_out: int, out_dtype: Any,
                 **kwargs: Any) -> np.ndarray:
    arrays = [_first_block(b) for b in blocks[:n_arrays]]
    outputs = function(*arrays, *[_first_block(b) for b in blocks[n_arrays:]], **kwargs)
    return np.stack([np.asarray(o).astype(out_dtype, copy=False) for o in outputs])


def _spaxel_chunks(array: da.Array, working_copies: int, block_bytes: int | None) -> tuple[tuple[int, ...], ...]:
    """Spatial chunks of ``array`` (channel first), the first spatial axis split where a block would exceed the budget."""
    budget = default_block_bytes() if block_bytes is None else parse_block_bytes(block_bytes)
    chunks = [list(c) for c in array.chunks[1:]]
    if not chunks:
        return ()
    per_row = array.shape[0] * int(np.prod([max(c) for c in chunks[1:]], dtype=np.int64)) * 8 * working_copies
    rows = max(1, int(budget // max(per_row, 1)))
    chunks[0] = [piece for c in chunks[0] for piece in [rows] * (c // rows) + ([c % rows] if c % rows else [])]
    return tuple(tuple(c) for c in chunks)


def map_spaxel_blocks(
    function: Callable[..., Sequence[np.ndarray]],
    *arrays: xr.DataArray,
    per_channel: Sequence[xr.DataArray] = (),
    n_out: int,
    dtype: Any = np.float64,
    working_copies: int = 1,
    block_bytes: int | str | None = None,
    **kwargs: Any,
) -> list[xr.DataArray]:
    """Apply a per-spaxel kernel along the whole channel axis, one block of spaxels per task.

    Each task calls ``function(*blocks, *per_channel_vectors, **kwargs)``
    with every array's block ``(channel, *spatial_block)`` (the channel axis
    whole: a fit along it needs every channel) and the whole 1-D
    ``per_channel`` vectors, and gets back ``n_out`` maps of the block's
    spatial shape.  The spatial chunks are those of the first array, the
    first spatial axis split further so that ``working_copies`` float64
    copies of one block fit ``block_bytes`` (default
    :func:`default_block_bytes`); channel chunks are merged (a rechunk).
    numpy-backed inputs are computed at once.

    Parameters
    ----------
    function : callable
        ``function(*blocks, *per_channel, **kwargs) -> n_out arrays`` of the spatial block shape.
    *arrays : xarray.DataArray
        Inputs with the same dims, ``channel`` among them.
    per_channel : sequence of xarray.DataArray
        1-D vectors along ``channel`` handed over whole.
    n_out : int
        Number of maps ``function`` returns.
    dtype : dtype, optional
        dtype of the outputs.
    working_copies : int, optional
        How many float64 copies of a block the kernel holds at once.
    block_bytes : int or str, optional
        Memory budget of one task.

    Returns
    -------
    list of xarray.DataArray
        ``n_out`` maps with the non-channel dims of the first array (no coords).

    Examples
    --------
    >>> cube = xr.DataArray(np.ones((5, 3, 4)), dims=("channel", "y", "x")).chunk({"channel": 2, "x": 3})
    >>> v = xr.DataArray(np.arange(5.0), dims="channel")
    >>> s0, s1 = map_spaxel_blocks(lambda b, w: [b.sum(0), np.tensordot(w, b, 1)], cube, per_channel=[v], n_out=2)
    >>> s1.chunks, s0.values[0].tolist(), float(s1[0, 0])
    (((3,), (3, 1)), [5.0, 5.0, 5.0, 5.0], 10.0)
    """
    first = arrays[0]
    rest = tuple(d for d in first.dims if d != "channel")
    datas = [a.transpose("channel", *rest).data for a in arrays]
    vectors = [np.asarray(p.values) if not _is_lazy(p.data) else p.data for p in per_channel]
    if not any(_is_lazy(d) for d in datas):
        outputs = function(*[np.asarray(d) for d in datas], *[np.asarray(p) for p in vectors], **kwargs)
        return [xr.DataArray(np.asarray(o).astype(dtype, copy=False), dims=rest) for o in outputs]
    lead = next(d for d in datas if _is_lazy(d))
    spatial = _spaxel_chunks(lead, positive_int("working_copies", working_copies), block_bytes)
    chunks = ((lead.shape[0],),) + spatial
    index = tuple(range(len(rest) + 1))
    args: list[Any] = []
    for d in datas:
        d = d if _is_lazy(d) else da.from_array(np.asarray(d), chunks=chunks)
        args += [d.rechunk(chunks), index]
    for p in vectors:
        column = p if _is_lazy(p) else da.from_array(np.asarray(p), chunks=-1)
        args += [column.rechunk(-1), (0,)]
    out_index = (-1,) + index[1:]
    stacked = da.blockwise(
        _spaxel_call, out_index, *args, new_axes={-1: int(n_out)}, concatenate=False, dtype=dtype,
        meta=np.empty((0,) * len(out_index), dtype=dtype), function=function, n_arrays=len(datas), n_out=n_out,
        out_dtype=dtype, **kwargs,
    )
    return [xr.DataArray(stacked[k], dims=rest) for k in range(n_out)]


def _find_chunk_managers() -> None:
    """Let xarray look up its chunk managers once, at import (public API; the lookup is cached).

    xarray scans every installed package's entry points for chunk managers
    (dask) the first time an array is chunked or mapped with dask, about
    0.05 s; done here, the first observation of a process does not pay it.
    """
    xr.DataArray(np.zeros(1)).chunk()


_find_chunk_managers()
