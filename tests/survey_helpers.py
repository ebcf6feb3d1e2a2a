"""Shared helpers for the survey tests: compare observation products between stores."""

from __future__ import annotations

import os

import numpy as np
import zarr


def _arrays(store: str, obs_id: str) -> dict[str, np.ndarray]:
    out = {}
    for part in ("rss", "cube", "truth"):
        group = zarr.open_group(store, path=f"obs/{obs_id}/{part}", mode="r", use_consolidated=False)
        for name, arr in group.arrays():
            out[f"{part}/{name}"] = arr[...]
    return out


def assert_same_products(store_a: str, store_b: str, obs_ids) -> None:
    """Every array of every observation is identical (values, dtype, NaNs) in both stores."""
    for obs_id in obs_ids:
        a, b = _arrays(store_a, obs_id), _arrays(store_b, obs_id)
        assert a.keys() == b.keys(), obs_id
        for key in a:
            assert a[key].dtype == b[key].dtype, (obs_id, key)
            assert np.array_equal(a[key], b[key], equal_nan=True), f"{obs_id} {key} differs"


def _obs_groups(store: str) -> list[str]:
    base = os.path.join(store, "obs")
    return sorted(n for n in os.listdir(base) if os.path.isfile(os.path.join(base, n, "zarr.json")))
