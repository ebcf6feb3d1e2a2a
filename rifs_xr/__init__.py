"""rifs_xr: fibre-IFU survey emulation for simulated galaxy cubes, on xarray and dask."""

__version__ = "0.1.0"
