"""Every public function and class has a numpydoc docstring with an Examples section (run as doctests)."""

from __future__ import annotations

import inspect

import pytest

import rifs_xr

PUBLIC = [
    name
    for name in rifs_xr.__all__
    if (inspect.isfunction(getattr(rifs_xr, name)) or inspect.isclass(getattr(rifs_xr, name)))
    and not (inspect.isclass(getattr(rifs_xr, name)) and issubclass(getattr(rifs_xr, name), BaseException))
]


@pytest.mark.parametrize("name", PUBLIC)
def test_public_api_has_examples(name):
    doc = inspect.getdoc(getattr(rifs_xr, name)) or ""
    assert "Examples" in doc and ">>>" in doc, f"{name} lacks an Examples section with a doctest"


def test_errors_share_one_base_class():
    errors = [getattr(rifs_xr, n) for n in rifs_xr.__all__ if inspect.isclass(getattr(rifs_xr, n))
              and issubclass(getattr(rifs_xr, n), BaseException)]
    assert len(errors) >= 6 and all(issubclass(e, rifs_xr.RifsError) for e in errors)


def test_accessor_registered_on_import():
    import xarray as xr

    assert hasattr(xr.Dataset({}), "rifs")
