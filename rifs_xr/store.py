"""Observation products in Zarr v3: one group with ``rss`` and ``cube``, a completion mark last.

Layout of an observation group::

    <group>/            attrs: rifs_product = "observation", rifs_complete = 1 (written last)
    <group>/rss/        flux, ivar (fibre, channel); chunks (all fibres, channel block)
    <group>/cube/       flux, ivar, mask (channel, y, x); chunks (channel block, full y, full x)

Dask chunks are made uniform along ``channel`` before writing so that they
match the Zarr chunks exactly (misaligned parallel writes can silently lose
data); groups are written with ``consolidated=False``.  Writing first removes
any completion mark, so an interrupted write leaves a group that
:func:`open_observation` refuses.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import xarray as xr
import zarr

from .errors import IncompleteObservationError, StoreError

__all__ = ["write_observation", "open_observation", "is_complete", "COMPLETE_ATTR"]

#: Attribute marking a fully written observation group.
COMPLETE_ATTR = "rifs_complete"


def _uniform_channel_chunks(ds: xr.Dataset) -> xr.Dataset:
    out = ds.copy()
    for name, var in ds.data_vars.items():
        out[name].encoding = {}
        if var.chunks is None or "channel" not in var.dims:
            continue
        axis = var.dims.index("channel")
        sizes = var.chunks[axis]
        if len(set(sizes[:-1])) > 1 or (len(sizes) > 1 and sizes[-1] > sizes[0]):
            out[name] = var.chunk({"channel": max(sizes)})
        others = {d: -1 for d in var.dims if d != "channel"}
        out[name] = out[name].chunk(others)
    for name in out.coords:
        out[name].encoding = {}
    return out


def _storable(ds: xr.Dataset) -> xr.Dataset:
    from .observe import _json_safe

    out = _uniform_channel_chunks(ds)
    out.attrs = _json_safe(dict(ds.attrs))
    for name in out.variables:
        out[name].attrs = _json_safe(dict(out[name].attrs))
    return out


def _group_path(path: str, group: str | None) -> str:
    return path if not group else f"{path.rstrip('/')}/{group.strip('/')}"


def is_complete(path: Any, group: str | None = None) -> bool:
    """Whether the observation group at ``path``/``group`` carries its completion mark."""
    try:
        root = zarr.open_group(os.fspath(path), path=group or "", mode="r")
    except Exception:  # missing or unreadable group
        return False
    return bool(root.attrs.get(COMPLETE_ATTR, False))


def write_observation(
    observation: Any,
    path: Any,
    *,
    group: str | None = None,
    overwrite: bool = False,
    compute: bool = True,
    extra: dict[str, xr.Dataset] | None = None,
    attrs: dict[str, Any] | None = None,
) -> str:
    """Write an :class:`~rifs_xr.observe.Observation` to a Zarr group.

    Parameters
    ----------
    observation : Observation
        Lazy products; they are computed while writing, with the active dask scheduler.
    path : str or path-like
        Zarr store (a directory).
    group : str, optional
        Group inside the store (default: the root).
    overwrite : bool
        Replace an existing observation (complete or not).  Without it an
        existing *complete* group is an error, an incomplete one is redone.
    compute : bool
        Must be True (the completion mark can only follow the data).
    extra : dict of Dataset, optional
        More sub-groups to write (e.g. ``{"truth": ideal_moments}``).
    attrs : dict, optional
        Attributes of the observation group.

    Returns
    -------
    str
        The group's path.
    """
    if not compute:
        raise StoreError("write_observation needs compute=True: the completion mark must be written after the data")
    store = os.fspath(path)
    target = group or ""
    if is_complete(store, group) and not overwrite:
        raise StoreError(
            f"{_group_path(store, group)} already holds a complete observation; pass overwrite=True to replace it"
        )
    root = zarr.open_group(store, mode="a")
    node = root.require_group(target) if target else root
    node.attrs.pop(COMPLETE_ATTR, None)  # not complete until the very end
    node.attrs.update({"rifs_product": "observation", COMPLETE_ATTR: 0})
    parts = {"rss": observation.rss, "cube": observation.cube, **(extra or {})}
    for name, ds in parts.items():
        sub = f"{target}/{name}" if target else name
        _storable(ds).to_zarr(store, group=sub, mode="w", consolidated=False, zarr_format=3)
    from .observe import _json_safe

    node = zarr.open_group(store, path=target, mode="a")
    node.attrs.update(_json_safe({**(attrs or {}), "rifs_parts": ",".join(parts), "rifs_written_unix": time.time()}))
    node.attrs[COMPLETE_ATTR] = 1
    return _group_path(store, group)


def open_observation(path: Any, group: str | None = None, *, chunks: Any = None) -> Any:
    """Reopen a written observation lazily; refuse an incomplete one.

    Raises
    ------
    IncompleteObservationError
        If the group lacks its completion mark (an interrupted or failed write).
    """
    from .observe import Observation

    store = os.fspath(path)
    if not is_complete(store, group):
        raise IncompleteObservationError(
            f"{_group_path(store, group)} is not a complete observation (no '{COMPLETE_ATTR}' mark: the write was"
            " interrupted or failed); write it again"
        )
    prefix = f"{group.strip('/')}/" if group else ""
    kw = {"consolidated": False, "chunks": {} if chunks is None else chunks}
    rss = xr.open_zarr(store, group=f"{prefix}rss", **kw)
    cube = xr.open_zarr(store, group=f"{prefix}cube", **kw)
    if "mask" in rss and rss["mask"].dtype != bool and np.issubdtype(rss["mask"].dtype, np.integer):
        rss["mask"] = rss["mask"].astype(bool)
    return Observation(rss=rss, cube=cube)
