"""The reconstruction operator: (spaxel x fibre) weights of modified Shepard or drizzle, built once.

Bottrell & Hani 2022 eq. 5-8 (docs/architecture.md §2).  With raw weights
``w`` (``W`` below), per-fibre scalings ``alpha`` and the per-channel fibre
validity ``m``, every channel block is two sparse products
(:func:`~rifs_xr.kernels.reconstruction.combine`)::

    num = (alpha * W) @ (m * F)     den = W @ m     I = num / den
    V   = (alpha**2 * W**2) @ (m * V_f) / den**2

and one channel's transfer matrix is ``T = diag(1/den) W diag(alpha m)``
(:meth:`ReconstructionOperator.transfer`), the same normalisation
(:func:`~rifs_xr.kernels.reconstruction.normalisation_factor`).  Shepard:
``w = exp(-r**2 / 2 sigma**2)`` for ``r <= r_lim``, ``1/alpha = pi r_core**2``
in spaxels (Law et al. 2016, AJ 152, 83); drizzle: ``w`` the overlap area of
each fibre's drop with each spaxel (Sharp et al. 2015, MNRAS 446, 1551), the
``alpha`` of :func:`drizzle_alpha`.  Per-channel fibre positions (real MaNGA
RSS) use :class:`VaryingReconstructionOperator`: the weights of a block of
channels form one matrix block-diagonal over its channels
(:func:`~rifs_xr.kernels.reconstruction.combine_varying`).

``cfg`` below is a :class:`rifs_xr.reconstruct.Reconstruction` (any object
with its fields).
"""

from __future__ import annotations

import threading
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from .._conventions import ivar_from_variance, output_dtype, variance_from_ivar
from ..kernels.reconstruction import (
    combine,
    combine_varying,
    drizzle_patch_weights,
    drizzle_weights,
    drp_sample_coordinates,
    normalisation_factor,
    patches_to_matrix,
    shepard_patch_weights,
)
from .storage import read_operator, write_operator

# scratch buffers of the per-channel-position reconstruction, one set per worker thread: a task's sub-blocks and the
# tasks after it on the same thread reuse them (no page faults of fresh buffers per task; ~20 MiB, kept per thread)
_SCRATCH = threading.local()


def _thread_scratch() -> dict:
    work = getattr(_SCRATCH, "work", None)
    if work is None:
        work = _SCRATCH.work = {}
    return work


__all__ = [
    "ReconstructionOperator",
    "VaryingReconstructionOperator",
    "DRP_FIBRE_AREA_ARCSEC2",
    "channel_weights",
    "patch_weights",
    "patch_size",
    "low_threshold",
    "drizzle_alpha",
]

#: Fibre area assumed by the MaNGA pipeline's reconstruction, arcsec**2 (pi: a 2" core).
DRP_FIBRE_AREA_ARCSEC2: float = float(np.pi)
#: Spaxel-channels processed at once for static positions (keeps intermediates cache-sized).
SPAXEL_CHANNELS = 2**18


def drizzle_alpha(cfg: Any, drop_area: Any, n_exposures: int) -> Any:
    """Drizzle alpha: ``f**2 / A`` (``conserve="flux"``), ``1 / (A n_exp)`` (``"intensity"``); Sharp et al. 2015."""
    if cfg.conserve == "flux":
        return cfg.drop_fraction**2 / drop_area
    return 1.0 / (drop_area * n_exposures)


def _sample_coordinates(x: np.ndarray, y: np.ndarray, cfg: Any, grid: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Positions in sample units (spaxel (i, j) samples (u, v) = (j, i))."""
    ny, nx = grid
    if cfg.drp_compatible:
        return drp_sample_coordinates(x, y, grid, cfg.spaxel_arcsec)
    ps = cfg.spaxel_arcsec
    u = np.asarray(x, dtype=np.float64) / ps + (nx / 2 - 0.5)
    v = np.asarray(y, dtype=np.float64) / ps + (ny / 2 - 0.5)
    return u, v


def _shepard_alpha(cfg: Any, diameter: np.ndarray | None, n_fibre: int) -> np.ndarray:
    if cfg.drp_compatible:
        return np.full(n_fibre, cfg.spaxel_arcsec**2 / DRP_FIBRE_AREA_ARCSEC2)
    core_area_spaxels = np.pi * (diameter / 2) ** 2 / cfg.spaxel_arcsec**2
    return 1.0 / core_area_spaxels


def patch_weights(
    x: np.ndarray, y: np.ndarray, diameter: np.ndarray | None, cfg: Any, grid: tuple[int, int], n_exposures: int = 1,
    work: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Patches of raw weights for positions of shape S (fibre last) and alpha (broadcastable to S).

    ``work``: reusable buffers (:func:`~rifs_xr.kernels.reconstruction.scratch`); the Shepard patches
    are then views of them, valid until the next call with the same ``work``.
    """
    ny, nx = grid
    ps = cfg.spaxel_arcsec
    if cfg.method == "shepard":
        u, v = _sample_coordinates(x, y, cfg, grid)
        index, weight = shepard_patch_weights(
            u, v, grid, sigma_pixels=cfg.sigma_arcsec / ps, rlim_pixels=cfg.rlim_arcsec / ps, strict=cfg.drp_compatible,
            work=work,
        )
        return index, weight, _shepard_alpha(cfg, diameter, np.shape(x)[-1])
    xp = nx / 2 + np.asarray(x, dtype=np.float64) / ps
    yp = ny / 2 + np.asarray(y, dtype=np.float64) / ps
    rp = diameter * cfg.drop_fraction / 2 / ps
    index, weight, area = drizzle_patch_weights(xp, yp, rp, grid, method=cfg.overlap)
    return index, weight, drizzle_alpha(cfg, area, n_exposures)


def channel_weights(
    x: np.ndarray, y: np.ndarray, diameter: np.ndarray | None, cfg: Any, grid: tuple[int, int], *,
    n_exposures: int = 1, varying: bool = False,
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Raw weights (n_spaxel, n_fibre) and alpha (n_fibre,) of one channel's positions (arcsec).

    ``varying``: the positions are one channel of per-channel positions (the
    drizzle weights then come from the patch rule the blocks use).
    """
    ny, nx = grid
    if cfg.method == "drizzle" and not varying:
        w, drop_area = drizzle_weights(x, y, diameter * cfg.drop_fraction, grid, cfg.spaxel_arcsec, method=cfg.overlap)
        return w, drizzle_alpha(cfg, drop_area, n_exposures)
    index, weight, alpha = patch_weights(x, y, diameter, cfg, grid, n_exposures)
    return patches_to_matrix(index, weight, ny * nx), np.broadcast_to(alpha, (x.size,)).astype(float)


def patch_size(cfg: Any, diameter: np.ndarray | None) -> int:
    """Spaxels in one fibre's weight patch."""
    if cfg.method == "shepard":
        m = 2 * int(np.floor(cfg.rlim_arcsec / cfg.spaxel_arcsec + 0.5)) + 1
    else:
        m = int(np.ceil(float(np.max(diameter)) * cfg.drop_fraction / cfg.spaxel_arcsec)) + 2
    return m * m


def low_threshold(cfg: Any, weights: sp.csr_matrix) -> float | None:
    """LOWCOV threshold: ``low_coverage_fraction`` x the median coverage depth over covered spaxels."""
    if cfg.low_coverage_fraction <= 0:
        return None
    depth = np.asarray(weights.sum(axis=1)).ravel()
    covered = depth[depth > 0]
    if not covered.size:
        return None
    return cfg.low_coverage_fraction * float(np.median(covered))


def normalises(cfg: Any) -> bool:
    """Whether the method divides by the coverage depth ``den`` (Shepard; drizzle conserving flux)."""
    return cfg.method == "shepard" or cfg.conserve == "flux"


def _to_ivar(var_out: np.ndarray | None, den: np.ndarray, dtype: Any) -> np.ndarray:
    if var_out is None:
        return np.zeros(den.shape, dtype=dtype)
    return ivar_from_variance(var_out, den > 0).astype(dtype, copy=False)


def _out_dtype(flux: np.ndarray, dtype: Any) -> Any:
    if dtype is not None:
        return dtype
    return output_dtype(flux.dtype)


def _empty_products(flux: np.ndarray, grid: tuple[int, int], dtype: Any) -> tuple[np.ndarray, ...]:
    """Output dtype and empty ``(channel, spaxel)`` flux, ivar and mask arrays for one channel block."""
    dtype = _out_dtype(flux, dtype)
    n = (flux.shape[0], grid[0] * grid[1])
    return dtype, np.empty(n, dtype=dtype), np.empty(n, dtype=dtype), np.empty(n, dtype=np.int32)


@dataclass(frozen=True, kw_only=True, eq=False)
class ReconstructionOperator:
    """The (spaxel x fibre) reconstruction weights of one geometry, built once, applied per channel block.

    Attributes
    ----------
    weights : scipy.sparse.csr_matrix, shape (ny * nx, n_fibre)
        Raw weights ``w`` before normalisation (spaxels row-major (y, x)).
    alpha : ndarray, shape (n_fibre,)
        Per-fibre scaling (flux per fibre -> flux per spaxel).
    grid : (ny, nx)
    normalise : bool
        Divide by the coverage depth ``den = w @ m``.
    low_coverage : float or None
        LOWCOV threshold on ``den``.
    config : dict
        The reconstruction's provenance attrs (``Reconstruction.to_attrs()``).

    Examples
    --------
    >>> from rifs_xr.reconstruct import Reconstruction
    >>> cfg = Reconstruction(grid=(8, 8))
    >>> op = ReconstructionOperator.from_positions(np.array([0.0]), np.array([0.0]), np.array([2.0]), cfg, (8, 8))
    >>> flux, ivar, mask = op.apply(np.ones((2, 1)), np.ones((2, 1), bool))
    >>> op.shape, flux.shape, round(float(flux[0, 4, 4]), 6)  # 1 / (core area in spaxels)
    ((64, 1), (2, 8, 8), 0.079577)
    """

    weights: sp.csr_matrix
    alpha: np.ndarray
    grid: tuple[int, int]
    normalise: bool = True
    low_coverage: float | None = None
    config: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "grid", (int(self.grid[0]), int(self.grid[1])))
        scaled = self.weights.multiply(np.asarray(self.alpha)[None, :]).tocsr()
        object.__setattr__(self, "_scaled", scaled)
        object.__setattr__(self, "_squared", scaled.multiply(scaled).tocsr())
        object.__setattr__(self, "_token", uuid.uuid4().hex)

    @classmethod
    def from_positions(
        cls, x: np.ndarray, y: np.ndarray, diameter: np.ndarray | None, cfg: Any, grid: tuple[int, int], *,
        n_exposures: int = 1, varying: bool = False,
    ) -> "ReconstructionOperator":
        """Build the weights of fibres at ``x``, ``y`` (arcsec, reconstruction sign) with cores ``diameter``."""
        w, alpha = channel_weights(x, y, diameter, cfg, grid, n_exposures=n_exposures, varying=varying)
        return cls(
            weights=w, alpha=np.asarray(alpha, dtype=float), grid=grid, normalise=normalises(cfg),
            low_coverage=low_threshold(cfg, w), config=dict(cfg.to_attrs()),
        )

    @property
    def matrix(self) -> sp.csr_matrix:
        """The raw weights ``w`` (spaxel x fibre)."""
        return self.weights

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny * nx, n_fibre)``."""
        return (int(self.weights.shape[0]), int(self.weights.shape[1]))

    @property
    def nnz(self) -> int:
        return int(self.weights.nnz)

    def apply(
        self, flux: np.ndarray, valid: np.ndarray, ivar: np.ndarray | None = None, *, dtype: Any = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One channel block, ``(channel, fibre)`` arrays -> cube ``flux``, ``ivar``, ``mask`` ``(channel, ny, nx)``.

        ``valid`` marks the fibre-channels to use.  Processed in sub-blocks of
        channels so that the (spaxel x channel) intermediates stay cache-sized;
        the loop runs over sub-blocks only.
        """
        dtype, out_flux, out_ivar, out_mask = _empty_products(flux, self.grid, dtype)
        ny, nx = self.grid
        nc = flux.shape[0]
        sub = max(1, SPAXEL_CHANNELS // (ny * nx))
        for start in range(0, nc, sub):
            sl = slice(start, min(start + sub, nc))
            var = None if ivar is None else variance_from_ivar(ivar[sl].T)
            cube, var_out, den, mask = combine(
                self.weights, None, flux[sl].T, valid[sl].T, var, normalise=self.normalise,
                low_coverage=self.low_coverage, scaled=self._scaled, squared=self._squared,
            )
            out_flux[sl] = cube.T
            out_mask[sl] = mask.T
            out_ivar[sl] = _to_ivar(var_out, den, dtype).T
        shape = (nc, ny, nx)
        return out_flux.reshape(shape), out_ivar.reshape(shape), out_mask.reshape(shape)

    def transfer(self, valid: np.ndarray) -> sp.csr_matrix:
        """The transfer matrix of one channel with fibre validity ``valid`` (n_fibre,): ``T = diag(f) W diag(alpha m)``."""
        m = np.asarray(valid).astype(float)
        factor = normalisation_factor(np.asarray(self.weights @ m).ravel(), self.normalise)
        T = (sp.diags(factor) @ self.weights @ sp.diags(self.alpha * m)).tocsr()
        T.eliminate_zeros()
        return T

    def __dask_tokenize__(self) -> str:
        return self._token

    def to_netcdf(self, path: Any) -> None:
        """Write the weights (CSR), alpha and geometry attrs to a netCDF-4 file (reload with :meth:`from_netcdf`)."""
        attrs = {"grid_ny": self.grid[0], "grid_nx": self.grid[1], "normalise": int(self.normalise),
                 "low_coverage": self.low_coverage}
        attrs.update({f"config_{k}": v for k, v in self.config.items()})
        write_operator(path, "ReconstructionOperator", self.weights, {"alpha": ("fibre", np.asarray(self.alpha, float))}, attrs)

    @classmethod
    def from_netcdf(cls, path: Any) -> "ReconstructionOperator":
        """The operator written by :meth:`to_netcdf`."""
        matrix, vectors, attrs = read_operator(path, "ReconstructionOperator")
        low = attrs.get("low_coverage")
        return cls(
            weights=matrix, alpha=vectors["alpha"], grid=(int(attrs["grid_ny"]), int(attrs["grid_nx"])),
            normalise=bool(attrs["normalise"]), low_coverage=None if low is None else float(low),
            config={k[len("config_"):]: v for k, v in attrs.items() if k.startswith("config_")},
        )


@dataclass(frozen=True, kw_only=True, eq=False)
class VaryingReconstructionOperator:
    """Reconstruction with per-channel fibre positions: the weights of each block of channels built in its task.

    Attributes
    ----------
    cfg : Reconstruction
    diameter : ndarray or None, shape (n_fibre,)
        Core diameters, arcsec.
    grid : (ny, nx)
    low_coverage : float or None
        One LOWCOV threshold per cube.
    sub : int
        Channels whose weights are built at once (one block-diagonal matrix).
    n_exposures : int
    """

    cfg: Any
    diameter: np.ndarray | None
    grid: tuple[int, int]
    low_coverage: float | None
    sub: int
    n_exposures: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "_token", uuid.uuid4().hex)

    def apply(
        self, flux: np.ndarray, valid: np.ndarray, x: np.ndarray, y: np.ndarray, ivar: np.ndarray | None = None, *,
        dtype: Any = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One channel block, ``(channel, fibre)`` arrays and positions -> cube ``flux``, ``ivar``, ``mask``."""
        dtype, out_flux, out_ivar, out_mask = _empty_products(flux, self.grid, dtype)
        ny, nx = self.grid
        nc = flux.shape[0]
        work = _thread_scratch()  # buffers shared by the sub-blocks and tasks on this thread
        for start in range(0, nc, self.sub):
            sl = slice(start, min(start + self.sub, nc))
            xb, yb = x[sl], y[sl]
            ok = valid[sl] & np.isfinite(xb) & np.isfinite(yb)
            index, weight, alpha = patch_weights(xb, yb, self.diameter, self.cfg, self.grid, self.n_exposures, work)
            var = None if ivar is None else variance_from_ivar(ivar[sl])
            cube, var_out, den, mask = combine_varying(
                index, weight, flux[sl], ok, var, alpha=alpha, n_spaxel=ny * nx, normalise=normalises(self.cfg),
                low_coverage=self.low_coverage, work=work,
            )
            out_flux[sl] = cube
            out_ivar[sl] = _to_ivar(var_out, den, dtype)
            out_mask[sl] = mask
        shape = (nc, ny, nx)
        return out_flux.reshape(shape), out_ivar.reshape(shape), out_mask.reshape(shape)

    def __dask_tokenize__(self) -> str:
        return self._token
