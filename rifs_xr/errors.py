"""One exception family for the whole package.

Every error raised on purpose by :mod:`rifs_xr` is a :class:`RifsError`.
Subclasses also derive from the matching built-in exception so that generic
``except ValueError`` code keeps working.  Messages state what was received,
what was expected, and how to fix it.
"""

from __future__ import annotations

__all__ = [
    "RifsError",
    "ValidationError",
    "UnitsError",
    "InputFormatError",
    "GeometryError",
    "IncompleteObservationError",
    "StoreError",
]


class RifsError(Exception):
    """Base class of every error raised by rifs_xr."""


class ValidationError(RifsError, ValueError):
    """An argument or a configuration value is invalid."""


class UnitsError(ValidationError):
    """A unit is missing, unknown, or of the wrong physical type."""


class InputFormatError(RifsError, ValueError):
    """An input file or array does not have the layout that was expected."""


class GeometryError(ValidationError):
    """Fibres, grids or footprints that do not fit together (e.g. a fibre outside the cube)."""


class IncompleteObservationError(RifsError, RuntimeError):
    """A stored observation is missing its completion mark or some of its data."""


class StoreError(RifsError, RuntimeError):
    """A Zarr store cannot be used as asked (locked, holds a different plan, ...)."""
