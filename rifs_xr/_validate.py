"""Small validation helpers shared by the configuration dataclasses.

Each helper raises :class:`~rifs_xr.errors.ValidationError` with a message that
names the argument, the value received and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from .errors import ValidationError


def finite_number(name: str, value: Any) -> float:
    """Return ``value`` as a float, or raise if it is not a finite real number."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValidationError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValidationError(f"{name} must be finite, got {value!r}")
    return out


def positive(name: str, value: Any, *, unit: str = "") -> float:
    """Return a finite float > 0, or raise naming ``name`` and ``value``."""
    out = finite_number(name, value)
    if out <= 0:
        suffix = f" {unit}" if unit else ""
        raise ValidationError(f"{name} must be > 0{suffix}, got {value!r}")
    return out


def non_negative(name: str, value: Any, *, unit: str = "") -> float:
    """Return a finite float >= 0, or raise naming ``name`` and ``value``."""
    out = finite_number(name, value)
    if out < 0:
        suffix = f" {unit}" if unit else ""
        raise ValidationError(f"{name} must be >= 0{suffix}, got {value!r}")
    return out


def in_range(name: str, value: Any, low: float, high: float, *, unit: str = "") -> float:
    """Return a finite float with ``low < value <= high``."""
    out = finite_number(name, value)
    if not (low < out <= high):
        suffix = f" {unit}" if unit else ""
        raise ValidationError(f"{name} must be in ({low}, {high}]{suffix}, got {value!r}")
    return out


def one_of(name: str, value: Any, choices: Iterable[str]) -> str:
    """Return ``value`` if it is one of ``choices`` (case-insensitive), else raise listing them."""
    choices = tuple(choices)
    if isinstance(value, str):
        for choice in choices:
            if value.lower() == choice.lower():
                return choice
    raise ValidationError(f"{name} must be one of {', '.join(map(repr, choices))}; got {value!r}")


def positive_int(name: str, value: Any) -> int:
    """Return ``value`` as an int >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValidationError(f"{name} must be an integer >= 1, got {value!r}")
    if value < 1:
        raise ValidationError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def float_array(name: str, value: Any, *, ndim: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite float64 array (optionally of a given ndim)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError(f"{name} must be numeric, got {type(value).__name__}") from None
    if ndim is not None and arr.ndim != ndim:
        raise ValidationError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValidationError(f"{name} must be finite; {bad} of {arr.size} values are NaN or inf")
    return arr
