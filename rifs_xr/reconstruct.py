"""Reconstruction: row-stacked spectra -> regular cube with inverse variance and mask.

Two methods (DESIGN §4):

``"shepard"`` (MaNGA DRP, Law et al. 2016)
    ``w = exp(-r**2 / 2 sigma**2)`` for ``r <= r_lim`` (defaults 0.7", 1.6"),
    ``W = alpha w / sum_k w`` with ``1/alpha = pi r_core**2`` in output spaxels.
``"drizzle"`` (SAMI, paper eq. 5-7)
    ``w`` = overlap area of each fibre's drop (diameter ``drop_fraction`` x
    core) with each spaxel, exact or with the paper's subsampled rule;
    ``alpha = drop_fraction**2 / sum_ij w`` (the ``(r_drop/r_core)**2`` flux
    rescaling included).  ``conserve="flux"`` normalises by ``sum_k w`` (a
    uniform sky stays uniform: spaxel values are flux per spaxel);
    ``conserve="intensity"`` drops that normalisation, as the paper's
    intensity-conserving variant (the cube sums to the fibres' total flux
    times ``drop_fraction**2``).

Fibre-channels are invalid where the flux is NaN, ``ivar <= 0`` or ``mask``
is set; this is handled for all channels of a block at once with two sparse
products.  Mask bits (:data:`MASK_BITS`, numbered as MaNGA's
MANGA_DRP3PIXMASK): ``NOCOV`` (bit 0, no valid fibre), ``LOWCOV`` (bit 1,
coverage depth below ``low_coverage_fraction`` of the median over covered
spaxels), ``DONOTUSE`` (bit 10, set with either).  Such spaxels get flux 0
and ivar 0 (LOWCOV spaxels keep their values).  Outputs are float64 for
float64 input and float32 for float32 input (computed in float64).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import xarray as xr

from . import __version__
from ._validate import in_range, one_of, positive
from .errors import GeometryError, ValidationError
from .kernels.overlap import OVERLAP_METHODS
from .kernels.reconstruction import MASK_BITS, combine, drizzle_weights, grid_centres, shepard_weights

__all__ = ["Reconstruction", "reconstruct", "reconstruction_weights", "default_grid", "MASK_BITS"]

_METHODS = ("shepard", "drizzle")
_CONSERVE = ("flux", "intensity")


@dataclass(frozen=True, kw_only=True)
class Reconstruction:
    """Parameters of the fibre-to-cube reconstruction.

    Parameters
    ----------
    method : {"shepard", "drizzle"}
    spaxel_arcsec : float
        Output spaxel size, arcsec (default 0.5).
    grid : (ny, nx), optional
        Output grid; default :func:`default_grid` (covers the footprint with a margin).
    sigma_arcsec, rlim_arcsec : float
        Shepard Gaussian width and cut-off radius, arcsec (0.7, 1.6).
    overlap : {"exact", "subsample"}
        Drizzle overlap rule.
    drop_fraction : float
        Drizzle drop diameter as a fraction of the core (SAMI: 0.5), in (0, 1].
    conserve : {"flux", "intensity"}
        Drizzle normalisation (see the module docstring).
    low_coverage_fraction : float
        LOWCOV threshold as a fraction of the median coverage depth (0.5); 0 disables.

    Examples
    --------
    >>> Reconstruction(method="drizzle", drop_fraction=0.5).spaxel_arcsec
    0.5
    """

    method: str = "shepard"
    spaxel_arcsec: float = 0.5
    grid: tuple[int, int] | None = None
    sigma_arcsec: float = 0.7
    rlim_arcsec: float = 1.6
    overlap: str = "exact"
    drop_fraction: float = 1.0
    conserve: str = "flux"
    low_coverage_fraction: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "method", one_of("method", self.method, _METHODS))
        object.__setattr__(self, "spaxel_arcsec", positive("spaxel_arcsec", self.spaxel_arcsec, unit="arcsec"))
        object.__setattr__(self, "sigma_arcsec", positive("sigma_arcsec", self.sigma_arcsec, unit="arcsec"))
        object.__setattr__(self, "rlim_arcsec", positive("rlim_arcsec", self.rlim_arcsec, unit="arcsec"))
        object.__setattr__(self, "overlap", one_of("overlap", self.overlap, OVERLAP_METHODS))
        object.__setattr__(self, "drop_fraction", in_range("drop_fraction", self.drop_fraction, 0.0, 1.0))
        object.__setattr__(self, "conserve", one_of("conserve", self.conserve, _CONSERVE))
        frac = float(self.low_coverage_fraction)
        if not 0 <= frac < 1:
            raise ValidationError(f"low_coverage_fraction must be in [0, 1), got {self.low_coverage_fraction!r}")
        if self.grid is not None:
            grid = tuple(self.grid)
            if len(grid) != 2 or not all(isinstance(n, (int, np.integer)) and n > 0 for n in grid):
                raise ValidationError(f"grid must be (ny, nx) positive integers, got {self.grid!r}")
            object.__setattr__(self, "grid", (int(grid[0]), int(grid[1])))

    @classmethod
    def manga(cls, **overrides: Any) -> "Reconstruction":
        """MaNGA DRP: modified Shepard, 0.5" spaxels, sigma 0.7", r_lim 1.6"."""
        return cls(**{"method": "shepard", **overrides})

    @classmethod
    def sami(cls, **overrides: Any) -> "Reconstruction":
        """SAMI: drizzle with a 50% drop, 0.5" spaxels, exact overlaps."""
        return cls(**{"method": "drizzle", "drop_fraction": 0.5, **overrides})

    def to_attrs(self) -> dict[str, Any]:
        """Provenance attributes."""
        out: dict[str, Any] = {"method": self.method, "spaxel_arcsec": self.spaxel_arcsec}
        if self.method == "shepard":
            out.update(sigma_arcsec=self.sigma_arcsec, rlim_arcsec=self.rlim_arcsec)
        else:
            out.update(overlap=self.overlap, drop_fraction=self.drop_fraction, conserve=self.conserve)
        out["low_coverage_fraction"] = float(self.low_coverage_fraction)
        return out


def as_reconstruction(value: Any, **overrides: Any) -> Reconstruction:
    """A :class:`Reconstruction` from a config object, a method name, or None (Shepard)."""
    if isinstance(value, Reconstruction):
        if overrides:
            from dataclasses import replace

            return replace(value, **overrides)
        return value
    if value is None:
        value = "shepard"
    if isinstance(value, str):
        name = one_of("method", value, _METHODS)
        base = Reconstruction.sami if name == "drizzle" else Reconstruction.manga
        return base(**overrides)
    raise ValidationError(f"reconstruction must be 'shepard', 'drizzle' or a Reconstruction, got {value!r}")


def default_grid(x_arcsec: np.ndarray, y_arcsec: np.ndarray, spaxel_arcsec: float) -> tuple[int, int]:
    """Square, even grid covering the fibres with a margin (the MaNGA DRP's size rule).

    ``n = floor(D / spaxel) + ceil(5" / spaxel)``, made even, where ``D`` is
    the larger extent of the fibre centres plus 1" (the spread that
    differential refraction adds across the MaNGA band), floored to whole
    arcsec.  For the MaNGA presets at 0.5" this gives the real cube sizes:
    34 x 34 spaxels for N19 and 74 x 74 for N127.

    Examples
    --------
    >>> default_grid(np.array([-15.5, 15.5]), np.array([0.0, 0.0]), 0.5)
    (74, 74)
    """
    extent = max(np.ptp(x_arcsec), np.ptp(y_arcsec)) + 1.0
    n = int(np.floor(np.floor(extent) / spaxel_arcsec + 1e-9)) + int(np.ceil(5.0 / spaxel_arcsec - 1e-9))
    n += n % 2
    return (n, n)


def _fibre_positions(rss: xr.Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    for name in ("x", "y", "core_diameter"):
        if name not in rss.variables:
            raise ValidationError(f"the RSS lacks the {name!r} coordinate (arcsec per fibre); build it with observe_fibres")
    x = np.asarray(rss["x"].values, float)
    y = np.asarray(rss["y"].values, float)
    d = np.asarray(rss["core_diameter"].values, float)
    if x.ndim != 1:
        raise ValidationError(
            "fibre positions vary with channel (x has dims"
            f" {rss['x'].dims}); per-channel positions are not supported by reconstruct yet"
        )
    return x, y, d


def reconstruction_weights(rss: xr.Dataset, config: Reconstruction | str | None = None, **options: Any) -> tuple[sp.csr_matrix, np.ndarray, tuple[int, int]]:
    """Raw (unnormalised) reconstruction weights of every fibre on the output grid.

    Returns
    -------
    weights : scipy.sparse.csr_matrix, shape (ny * nx, n_fibre)
        ``w`` before normalisation (spaxels in row-major (y, x) order).
    alpha : ndarray, shape (n_fibre,)
        Per-fibre scaling.
    grid : (ny, nx)

    Examples
    --------
    >>> import xarray as xr
    >>> rss = xr.Dataset(coords={"x": ("fibre", [0.0]), "y": ("fibre", [0.0]),
    ...                          "core_diameter": ("fibre", [2.0])})
    >>> w, alpha, grid = reconstruction_weights(rss, "shepard", grid=(8, 8))
    >>> w.shape, round(float(alpha[0]), 6)
    ((64, 1), 0.079577)
    """
    cfg = as_reconstruction(config, **options)
    x, y, d = _fibre_positions(rss)
    grid = cfg.grid or default_grid(x, y, cfg.spaxel_arcsec)
    ny, nx = grid
    half_x, half_y = nx * cfg.spaxel_arcsec / 2, ny * cfg.spaxel_arcsec / 2
    if cfg.grid is not None and np.any((np.abs(x) + d / 2 > half_x) | (np.abs(y) + d / 2 > half_y)):
        raise GeometryError(
            f"grid={cfg.grid} ({nx * cfg.spaxel_arcsec:g} x {ny * cfg.spaxel_arcsec:g} arcsec) is smaller than the"
            f" fibre footprint ({np.ptp(x) + d.max():.3g} x {np.ptp(y) + d.max():.3g} arcsec); enlarge it or"
            " leave grid=None"
        )
    core_area_spaxels = np.pi * (d / 2) ** 2 / cfg.spaxel_arcsec**2
    if cfg.method == "shepard":
        w = shepard_weights(x, y, grid, cfg.spaxel_arcsec, sigma_arcsec=cfg.sigma_arcsec, rlim_arcsec=cfg.rlim_arcsec)
        alpha = 1.0 / core_area_spaxels
    else:
        w, drop_area = drizzle_weights(x, y, d * cfg.drop_fraction, grid, cfg.spaxel_arcsec, method=cfg.overlap)
        alpha = cfg.drop_fraction**2 / drop_area
    return w, alpha, grid


def _valid(rss: xr.Dataset) -> xr.DataArray:
    valid = np.isfinite(rss["flux"])
    if "ivar" in rss:
        valid = valid & (rss["ivar"] > 0)
    if "mask" in rss:
        valid = valid & ~rss["mask"].astype(bool)
    return valid


def _block(flux, valid, ivar=None, *, weights, alpha, normalise, low, grid, dtype):
    """One channel block: (..., fibre) arrays with channel first -> cube planes."""
    ny, nx = grid
    f = flux.T
    m = valid.T
    var = None
    if ivar is not None:
        var = np.where(ivar.T > 0, 1.0 / np.where(ivar.T > 0, ivar.T, 1.0), 0.0)
    cube, var_out, den, mask = combine(weights, alpha, f, m, var, normalise=normalise, low_coverage=low)
    nc = f.shape[1]
    out_flux = cube.T.reshape(nc, ny, nx).astype(dtype)
    out_mask = mask.T.reshape(nc, ny, nx)
    if var_out is None:
        out_ivar = np.zeros_like(out_flux)
    else:
        good = (var_out > 0) & (den > 0)
        iv = np.where(good, 1.0 / np.where(good, var_out, 1.0), 0.0)
        out_ivar = iv.T.reshape(nc, ny, nx).astype(dtype)
    return out_flux, out_ivar, out_mask


def reconstruct(
    rss: xr.Dataset,
    method: str | Reconstruction | None = "shepard",
    *,
    grid: tuple[int, int] | None = None,
    spaxel_arcsec: float | None = None,
    **options: Any,
) -> xr.Dataset:
    """Reconstruct row-stacked spectra onto a regular cube.

    Parameters
    ----------
    rss : xarray.Dataset
        Row-stacked spectra (from :func:`rifs_xr.observe_fibres` or a reader):
        ``flux (fibre, channel)``, optional ``ivar``/``mask``, coords ``x``,
        ``y``, ``core_diameter`` (arcsec).
    method : {"shepard", "drizzle"} or Reconstruction
        Method name or a full configuration.
    grid : (ny, nx), optional
        Output grid in spaxels; default covers the footprint with a margin.
    spaxel_arcsec : float, optional
        Output spaxel size, arcsec (default 0.5).
    **options
        Any other :class:`Reconstruction` field (``sigma_arcsec``,
        ``rlim_arcsec``, ``overlap``, ``drop_fraction``, ``conserve``, ...).

    Returns
    -------
    xarray.Dataset
        ``flux``, ``ivar`` (0 where undefined), ``mask`` (int32 bits) with
        dims ``(channel, y, x)``, spaxel centres ``x``, ``y`` in arcsec.
        The ``ivar`` is all zeros when the RSS has none.  Lazy, chunked as
        the RSS channels.

    Examples
    --------
    >>> import numpy as np, xarray as xr
    >>> rss = xr.Dataset({"flux": (("fibre", "channel"), np.ones((1, 2)))},
    ...                  coords={"x": ("fibre", [0.0]), "y": ("fibre", [0.0]),
    ...                          "core_diameter": ("fibre", [2.0]), "channel": [0.0, 1.0]})
    >>> cube = reconstruct(rss, grid=(8, 8))
    >>> cube.flux.dims, round(float(cube.flux[0, 4, 4]), 6)  # 1 / (core area in spaxels)
    (('channel', 'y', 'x'), 0.079577)
    """
    overrides = dict(options)
    if grid is not None:
        overrides["grid"] = tuple(grid)
    if spaxel_arcsec is not None:
        overrides["spaxel_arcsec"] = spaxel_arcsec
    cfg = as_reconstruction(method, **overrides)
    if "flux" not in rss or rss["flux"].dims != ("fibre", "channel"):
        raise ValidationError("the RSS needs flux with dims ('fibre', 'channel')")
    weights, alpha, shape = reconstruction_weights(rss, cfg)
    normalise = cfg.method == "shepard" or cfg.conserve == "flux"
    low = None
    if cfg.low_coverage_fraction > 0:
        depth = np.asarray(weights.sum(axis=1)).ravel()
        covered = depth[depth > 0]
        if covered.size:
            low = cfg.low_coverage_fraction * float(np.median(covered))
    flux = rss["flux"]
    dtype = flux.dtype if np.issubdtype(flux.dtype, np.floating) else np.float64
    if flux.chunks is None:
        flux = flux.chunk({"fibre": -1, "channel": -1})
    else:
        flux = flux.chunk({"fibre": -1})
    chunks = {"fibre": -1, "channel": flux.chunks[1]}
    # drop non-index coordinates: chunking them would make xarray compare (compute) them when merging
    inputs = [flux.reset_coords(drop=True), _valid(rss).reset_coords(drop=True).chunk(chunks)]
    core = [["fibre"], ["fibre"]]
    if "ivar" in rss:
        inputs.append(rss["ivar"].reset_coords(drop=True).chunk(chunks))
        core.append(["fibre"])
    ny, nx = shape
    kwargs = {"weights": weights, "alpha": alpha, "normalise": normalise, "low": low, "grid": shape, "dtype": dtype}
    out_flux, out_ivar, out_mask = xr.apply_ufunc(
        _block,
        *inputs,
        kwargs=kwargs,
        input_core_dims=core,
        output_core_dims=[["y", "x"]] * 3,
        dask="parallelized",
        output_dtypes=[dtype, dtype, np.int32],
        dask_gufunc_kwargs={"output_sizes": {"y": ny, "x": nx}},
    )
    coords = {
        "channel": rss["channel"] if "channel" in rss.coords else np.arange(rss.sizes["channel"]),
        "y": ("y", grid_centres(ny, cfg.spaxel_arcsec), {"units": "arcsec", "long_name": "offset from field centre along rows"}),
        "x": ("x", grid_centres(nx, cfg.spaxel_arcsec), {"units": "arcsec", "long_name": "offset from field centre along columns"}),
    }
    attrs = {k: v for k, v in rss.attrs.items() if k != "product"}
    attrs.update({f"reconstruction_{k}": v for k, v in cfg.to_attrs().items()})
    attrs.update(
        {
            "product": "cube",
            "spaxel_arcsec": cfg.spaxel_arcsec,
            "mask_bits": ", ".join(f"{name}={bit}" for name, bit in MASK_BITS.items()),
            "rifs_xr_version": __version__,
        }
    )
    cube = xr.Dataset(
        {
            "flux": out_flux.transpose("channel", "y", "x"),
            "ivar": out_ivar.transpose("channel", "y", "x"),
            "mask": out_mask.transpose("channel", "y", "x"),
        },
        coords=coords,
        attrs=attrs,
    )
    cube["mask"].attrs.update({"flag_meanings": "NOCOV LOWCOV DONOTUSE", "flag_masks": [1, 2, 1024]})
    return cube
