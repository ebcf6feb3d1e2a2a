"""Figures: IFU designs over moment maps (paper Fig. 2) and ideal vs observed maps (paper Fig. 4).

matplotlib is an optional dependency, imported inside the functions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import xarray as xr

__all__ = ["plot_designs_over_map", "plot_moment_comparison"]

_PANELS = (
    ("surface_density", r"$\log_{10}\,\Sigma$", "viridis"),
    ("velocity", r"$\bar v$ [km s$^{-1}$]", "RdBu_r"),
    ("dispersion", r"$\sigma$ [km s$^{-1}$]", "magma"),
)


def _extent(ds: xr.Dataset, scale: float = 1.0) -> list[float]:
    x = ds["x"].values * scale
    y = ds["y"].values * scale
    dx = (x[1] - x[0]) if x.size > 1 else 1.0
    dy = (y[1] - y[0]) if y.size > 1 else 1.0
    return [x[0] - dx / 2, x[-1] + dx / 2, y[0] - dy / 2, y[-1] + dy / 2]


def _panel(ax, ds: xr.Dataset, name: str, label: str, cmap: str, scale: float, vlim=None):
    data = np.asarray(ds[name].values, float)
    if name == "surface_density":
        with np.errstate(divide="ignore", invalid="ignore"):
            data = np.where(data > 0, np.log10(data), np.nan)
    kw: dict[str, Any] = {"origin": "lower", "extent": _extent(ds, scale), "cmap": cmap, "interpolation": "nearest"}
    if vlim is not None:
        kw.update(vmin=vlim[0], vmax=vlim[1])
    image = ax.imshow(data, **kw)
    ax.figure.colorbar(image, ax=ax, label=label, fraction=0.046, pad=0.03)
    return image


def plot_designs_over_map(
    moments: xr.Dataset,
    designs: list[Any],
    *,
    kpc_per_arcsec: float,
    path: str | None = None,
):
    """Draw IFU designs (all dithered exposures) over a galaxy's surface-density map.

    Parameters
    ----------
    moments : xarray.Dataset
        Ideal moment maps with ``x``, ``y`` in kpc.
    designs : list of IFUDesign
        Designs to draw, one panel each.
    kpc_per_arcsec : float
        Angular scale at the chosen redshift (kpc per arcsec).
    path : str, optional
        Write the figure to this PNG file.

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> from rifs_xr import IFUDesign, moments
    >>> from rifs_xr.synthetic import exponential_disc
    >>> maps = moments(exponential_disc(n_pixels=40, galaxy_id="doc").to_dataset()).compute()
    >>> fig = plot_designs_over_map(maps, [IFUDesign.manga("N19")], kpc_per_arcsec=0.62)
    >>> len(fig.axes) >= 1
    True
    """
    import matplotlib.pyplot as plt

    n = len(designs)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.6), squeeze=False)
    for ax, design in zip(axes[0], designs):
        _panel(ax, moments, "surface_density", r"$\log_{10}\,\Sigma$ [M$_\odot$ kpc$^{-2}$]", "Greys", 1.0 / kpc_per_arcsec)
        design.plot(ax=ax)
        ax.set_title(f"{getattr(design, 'name', 'design')}")
        ax.set_xlabel("x [arcsec]")
        ax.set_ylabel("y [arcsec]")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def plot_moment_comparison(
    ideal: xr.Dataset,
    observed: xr.Dataset,
    *,
    kpc_per_arcsec: float,
    footprint_diameter_arcsec: float | None = None,
    title: str | None = None,
    path: str | None = None,
):
    """Ideal vs observed maps of surface density, velocity and dispersion (paper Fig. 4).

    Parameters
    ----------
    ideal : xarray.Dataset
        Moments of the input cube (``x``, ``y`` in kpc).
    observed : xarray.Dataset
        Moments of the reconstructed cube (``x``, ``y`` in arcsec).
    kpc_per_arcsec : float
        Angular scale at the redshift of the observation (kpc per arcsec);
        the ideal maps are drawn in arcsec at that redshift.
    footprint_diameter_arcsec : float, optional
        IFU footprint drawn as a circle on every panel.
    title : str, optional
    path : str, optional
        Write the figure to this PNG file.

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> from rifs_xr import moments, observe
    >>> from rifs_xr.synthetic import exponential_disc
    >>> cube = exponential_disc(n_pixels=40, galaxy_id="doc").to_dataset()
    >>> obs = observe(cube, design="N19", redshift=0.03, seeing=1.5)
    >>> fig = plot_moment_comparison(moments(cube).compute(), obs.moments().compute(), kpc_per_arcsec=0.62,
    ...                              footprint_diameter_arcsec=12.5)
    >>> len(fig.axes)  # 6 panels and their colour bars
    12
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, axes = plt.subplots(3, 2, figsize=(8.0, 10.5))
    to_arcsec = 1.0 / kpc_per_arcsec
    half = None
    if footprint_diameter_arcsec:
        half = 0.5 * footprint_diameter_arcsec * 1.15
    for row, (name, label, cmap) in enumerate(_PANELS):
        vlim = None
        if name == "velocity":
            finite = np.abs(np.asarray(observed[name].values))
            finite = finite[np.isfinite(finite)]
            v = float(np.nanpercentile(finite, 98)) if finite.size else 1.0
            vlim = (-v, v)
        elif name == "dispersion":
            finite = np.concatenate([np.ravel(ideal[name].values), np.ravel(observed[name].values)])
            finite = finite[np.isfinite(finite)]
            if finite.size:
                vlim = (float(np.nanpercentile(finite, 2)), float(np.nanpercentile(finite, 98)))
        for col, (ds, scale, label_kind) in enumerate(((ideal, to_arcsec, "ideal"), (observed, 1.0, "observed"))):
            ax = axes[row, col]
            unit_label = label if name != "surface_density" else (
                r"$\log_{10}\,\Sigma$ [M$_\odot$ kpc$^{-2}$]" if col == 0 else r"$\log_{10}\,\Sigma$ [M$_\odot$ arcsec$^{-2}$]"
            )
            _panel(ax, ds, name, unit_label, cmap, scale, vlim)
            if footprint_diameter_arcsec:
                ax.add_patch(Circle((0, 0), footprint_diameter_arcsec / 2, fill=False, color="k", lw=1.2, ls="--"))
            if half is not None:
                ax.set_xlim(-half, half)
                ax.set_ylim(-half, half)
            ax.set_xlabel("x [arcsec]")
            ax.set_ylabel("y [arcsec]")
            if row == 0:
                ax.set_title(label_kind)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
