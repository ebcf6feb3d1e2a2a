"""Fibre integration: cube -> row-stacked spectra (RSS), lazily, channel block by block.

The aperture operator ``A = F · P`` (fibre x pixel, :mod:`scipy.sparse`) is a
:class:`~rifs_xr.operators.FibreOperator`, built once per observation from the
design, the cube's angular pixel scale and its field centre, optionally with
the seeing folded in (docs/architecture.md §2), and applied to channel blocks
with :func:`rifs_xr._plumbing.planes_to_rows` (a :func:`dask.array.blockwise`
that hands each task its block as read, without a copy); the operator enters
the dask graph once.  When the seeing varies with wavelength, a
:class:`~rifs_xr.operators.SeeingBlockOperators` (the aperture patches) enters
the graph instead and each block's task folds in the kernel at that block's
wavelengths.  Build an operator once with :func:`fibre_operator` and pass it
to :func:`observe_fibres` (``operator=``) to apply it to many cubes of the
same geometry.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import xarray as xr

from . import __version__
from ._conventions import ivar_from_variance, output_dtype, stage_attrs, variance_from_ivar
from ._plumbing import merge_chunks_upto, planes_to_rows, rechunk
from ._validate import one_of
from .errors import GeometryError, ValidationError
from .conditions import as_effects, exposure_index, exposure_operators, refracted_positions
from .kernels.overlap import OVERLAP_METHODS
from .operators import FibreOperator, SeeingBlockOperators
from .placement import Placement
from .seeing import as_seeing

__all__ = ["FibreOperator", "fibre_operator", "observe_fibres", "fibre_table", "cube_pixel_scale_arcsec"]

#: Policies for fibres entirely outside the cube (``outside=``).
OUTSIDE_POLICIES = ("raise", "mask")


def fibre_table(design: Any, *, seed: Any = None) -> xr.Dataset:
    """The fibres of every exposure as a Dataset (dim ``fibre``).

    ``design`` is an :class:`~rifs_xr.designs.IFUDesign` (its ``fibres(seed)``
    is used) or a Dataset with ``x``, ``y`` (arcsec), ``core_diameter``
    (arcsec) and ``exposure`` per fibre.  Optional ``x_true``, ``y_true``
    (arcsec) are where the fibres really were (with the astrometric jitter):
    the sky is integrated there, while ``x``, ``y`` are the nominal positions
    the reconstruction uses.
    """
    if ("x_true" in getattr(design, "variables", ())) != ("y_true" in getattr(design, "variables", ())):
        raise ValidationError("the fibre table has only one of x_true, y_true; give both (arcsec) or neither")
    if hasattr(design, "fibres") and callable(design.fibres):
        table = design.fibres(seed=seed)
    elif isinstance(design, xr.Dataset):
        table = design
    else:
        raise ValidationError(
            f"design must be an IFUDesign or a fibre Dataset, got {type(design).__name__};"
            " use rifs_xr.IFUDesign.manga('N127') or IFUDesign.from_positions(...)"
        )
    missing = [name for name in ("x", "y", "core_diameter") if name not in table.variables]
    if missing:
        raise ValidationError(f"the fibre table lacks {missing}; it needs x, y, core_diameter per fibre (arcsec)")
    if table.sizes.get("fibre", 0) == 0:
        raise ValidationError("the design has no fibres")
    if "exposure" not in table.variables:
        table = table.assign_coords(exposure=("fibre", np.zeros(table.sizes["fibre"], dtype=int)))
    diam = np.asarray(table["core_diameter"].values, dtype=float)
    if not np.all(np.isfinite(diam)) or np.any(diam <= 0):
        bad = np.flatnonzero(~(np.isfinite(diam) & (diam > 0)))
        raise ValidationError(f"core_diameter must be > 0 arcsec; fibres {bad[:10].tolist()} have {diam[bad[:10]].tolist()}")
    return table


def cube_pixel_scale_arcsec(cube: xr.Dataset, placement: Placement | None) -> float:
    """Angular pixel scale of a cube: from the placement (kpc cubes) or the cube itself (arcsec cubes)."""
    if "pixel_scale_arcsec" in cube.attrs and placement is None:
        return float(cube.attrs["pixel_scale_arcsec"])
    if "spaxel_arcsec" in cube.attrs and placement is None:
        return float(cube.attrs["spaxel_arcsec"])
    if placement is None:
        raise ValidationError(
            "the cube's pixels are in kpc, so a redshift is needed to place it on the sky: pass redshift="
        )
    if "pixel_scale_kpc" not in cube.attrs:
        raise ValidationError("the cube has no pixel_scale_kpc attribute; open it with rifs_xr.open_cube")
    return placement.arcsec_per_pixel(cube.attrs["pixel_scale_kpc"])


def _fibre_pixels(table: xr.Dataset, shape: tuple[int, int], scale_arcsec: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fibre centres and radii in cube pixels, at the fibres' TRUE positions (``x_true``, ``y_true`` when present)."""
    ny, nx = shape
    xname, yname = ("x_true", "y_true") if "x_true" in table.variables and "y_true" in table.variables else ("x", "y")
    x = nx / 2 + np.asarray(table[xname].values, float) / scale_arcsec
    y = ny / 2 + np.asarray(table[yname].values, float) / scale_arcsec
    r = np.asarray(table["core_diameter"].values, float) / 2 / scale_arcsec
    return x, y, r


def _positions(table: xr.Dataset, which: np.ndarray, n: int = 5) -> str:
    """The first ``n`` fibre positions selected by ``which``, as ``[(x, y), ...]`` in arcsec."""
    xy = list(zip(np.asarray(table["x"].values, float)[which].tolist(), np.asarray(table["y"].values, float)[which].tolist()))
    return f"{xy[:n]}{' ...' if len(xy) > n else ''}"


def _check_outside(coverage: np.ndarray, table: xr.Dataset, outside: str) -> np.ndarray:
    lost = coverage <= 0
    if np.any(lost) and outside == "raise":
        ids = np.asarray(table["fibre"].values if "fibre" in table.coords else np.arange(coverage.size))[lost]
        raise GeometryError(
            f"{int(lost.sum())} fibres lie entirely outside the cube (fibre ids {ids[:20].tolist()}"
            f"{' ...' if ids.size > 20 else ''} at (x, y) = {_positions(table, lost)} arcsec); use a larger cube or a lower redshift, or pass outside='mask'"
        )
    return lost


def fibre_operator(
    design: Any,
    *,
    shape: tuple[int, int],
    pixel_scale_arcsec: float,
    overlap: str = "exact",
    kernel: np.ndarray | None = None,
    outside: str = "raise",
    seed: Any = None,
) -> FibreOperator:
    """Build the aperture operator of a design on a cube grid.

    Parameters
    ----------
    design : IFUDesign or xarray.Dataset
        The fibres of every exposure (see :func:`fibre_table`).
    shape : (ny, nx)
        Cube grid shape in pixels.
    pixel_scale_arcsec : float
        Cube pixel size, in arcsec.
    overlap : {"exact", "subsample"}
        Exact circle-pixel areas, or the paper's subsampled rule.
    kernel : ndarray, optional
        PSF kernel at the cube's pixel scale, folded into the operator.
    outside : {"raise", "mask"}
        What to do with fibres entirely outside the cube.
    seed : int or numpy.random.Generator, optional
        Seed of the design's astrometric jitter.

    Examples
    --------
    >>> import xarray as xr
    >>> fibres = xr.Dataset({"x": ("fibre", [0.0]), "y": ("fibre", [0.0]), "core_diameter": ("fibre", [2.0])})
    >>> op = fibre_operator(fibres, shape=(20, 20), pixel_scale_arcsec=0.25)
    >>> round(float(op.matrix.sum()) * 0.25**2, 10) == round(np.pi, 10)
    True
    >>> op.apply(np.ones((2, 20, 20))).round(6)  # pi (1")^2 / (0.25")^2 pixels of unit value
    array([[50.265482],
           [50.265482]])
    """
    method = one_of("overlap", overlap, OVERLAP_METHODS)
    policy = one_of("outside", outside, OUTSIDE_POLICIES)
    table = fibre_table(design, seed=seed)
    x, y, r = _fibre_pixels(table, shape, pixel_scale_arcsec)
    op = FibreOperator.from_apertures(x, y, r, tuple(shape), pixel_scale_arcsec=pixel_scale_arcsec, method=method, kernel=kernel)
    _check_outside(op.coverage, table, policy)
    return op


def observe_fibres(
    cube: xr.Dataset,
    design: Any,
    *,
    redshift: float | None = None,
    placement: Placement | None = None,
    cosmology: Any = None,
    seeing: Any = None,
    overlap: str = "exact",
    outside: str = "raise",
    seed: Any = None,
    seeing_tolerance: float = 0.01, operator: FibreOperator | None = None, refraction: Any = None,
    exposure_conditions: Any = None,
) -> xr.Dataset:
    """Integrate a cube through the fibres of a design: the row-stacked spectra.

    Parameters
    ----------
    cube : xarray.Dataset
        A cube from :func:`rifs_xr.open_cube` (pixels in kpc) or an observed
        cube with ``pixel_scale_arcsec``/``spaxel_arcsec`` in its attrs.
    design : IFUDesign or xarray.Dataset
        The fibres of every exposure.
    redshift : float, optional
        Source redshift (> 0); places a kpc cube on the sky.
    placement : Placement, optional
        Alternative to ``redshift``/``cosmology``.
    cosmology : astropy.cosmology.Cosmology, optional
        Default Planck 2015.
    seeing : Seeing, float or None
        PSF folded into the fibre operator (a float is a MaNGA double-Gaussian
        FWHM in arcsec at 5400 Angstrom); None for no seeing.  On wavelength
        cubes the FWHM scales as ``(lambda / 5400 A)**(-1/5)`` unless the
        Seeing says ``wavelength_dependent=False`` (:meth:`Seeing.resolved`);
        on velocity cubes it is constant.
    overlap : {"exact", "subsample"}
        Circle-pixel overlap rule.
    outside : {"raise", "mask"}
        Fibres entirely outside the cube raise a :class:`GeometryError`
        naming them, or are kept with NaN flux.
    seed : int, optional
        Seed of the design's astrometric jitter.
    seeing_tolerance : float
        For wavelength-dependent seeing: maximum relative FWHM variation
        inside one channel block (default 1%); 0 builds the operator per
        channel (exact, slower).
    operator : FibreOperator, optional
        An operator built before (:func:`fibre_operator`, or
        :meth:`FibreOperator.from_netcdf`) for this design on this cube grid,
        with the seeing folded in as ``seeing`` says (constant seeing only):
        it is applied instead of building one.  Its grid, pixel scale, fibre
        count and overlap rule must match.
    refraction, exposure_conditions : Refraction, ExposureConditions, optional (default None: none)
        DAR (``x``, ``y`` become ``(fibre, channel)``), per-exposure seeing: one operator per exposure and channel block.

    Returns
    -------
    xarray.Dataset
        ``flux (fibre, channel)`` (+ ``ivar`` when the cube has variance or
        ivar: ``V_fibre = sum_p A**2 V_p``; + ``mask`` when the cube has a
        mask: True where the fibre touches a masked pixel), coords
        ``fibre``, ``exposure``, ``x``, ``y`` (arcsec: the nominal positions,
        what the pipeline believes and reconstructs at), ``x_true``,
        ``y_true`` (arcsec: where the sky was integrated, nominal plus the
        design's astrometric jitter), ``core_diameter`` (arcsec), ``coverage``.  Output dtype follows the input (float32 in,
        float32 out; computed in float64).

    Examples
    --------
    >>> import numpy as np, xarray as xr
    >>> from rifs_xr.io import open_cube
    >>> cube = open_cube(np.ones((3, 40, 40)), channel=[0, 1, 2], channel_units="km/s", pixel_scale_kpc=0.25)
    >>> fibres = xr.Dataset({"x": ("fibre", [0.0, 2.5]), "y": ("fibre", [0.0, 0.0]),
    ...                      "core_diameter": ("fibre", [2.0, 2.0])})
    >>> rss = observe_fibres(cube, fibres, redshift=0.03)
    >>> rss.flux.dims, rss.sizes["fibre"]
    (('fibre', 'channel'), 2)
    """
    if placement is None and redshift is not None:
        placement = Placement(redshift=redshift, cosmology=cosmology)
    refraction, exposure_conditions = as_effects(refraction, exposure_conditions)
    scale = cube_pixel_scale_arcsec(cube, placement)
    table = fibre_table(design, seed=seed)
    method = one_of("overlap", overlap, OVERLAP_METHODS)
    policy = one_of("outside", outside, OUTSIDE_POLICIES)
    psf = as_seeing(seeing)
    shape = (cube.sizes["y"], cube.sizes["x"])
    if placement is not None and "pixel_scale_kpc" in cube.attrs:
        placement.check_cube_size(max(shape), cube.attrs["pixel_scale_kpc"], float(np.min(table["core_diameter"].values)))
    if psf is not None:  # "auto" (None): wavelength dependent on wavelength cubes only
        psf = psf.resolved(cube.attrs.get("channel_type"))
    if refraction is not None or getattr(exposure_conditions, "seeing_fwhm_arcsec", None) is not None:
        apply, lost, coverage, seeing_mode, n_blocks = _exposure_apply(
            cube, table, (shape, scale, method, policy), psf, refraction, exposure_conditions, seeing_tolerance, operator)
    elif psf is not None and psf.wavelength_dependent:
        if operator is not None:
            raise ValidationError(
                "operator= takes a FibreOperator of constant seeing; this seeing varies with wavelength"
                " (Seeing(..., wavelength_dependent=False) keeps it constant), so pass operator=None"
            )
        family = SeeingBlockOperators.from_apertures(
            *_fibre_pixels(table, shape, scale), shape, pixel_scale_arcsec=scale, seeing=psf, method=method
        )
        lost = _check_outside(family.coverage, table, policy)
        apply, n_blocks = _varying_apply(cube, family, psf, seeing_tolerance)
        coverage, seeing_mode = family.coverage, "fused per channel block"
    else:
        if operator is None:
            x, y, r = _fibre_pixels(table, shape, scale)
            kernel = psf.kernel(scale) if psf is not None else None
            operator = FibreOperator.from_apertures(x, y, r, shape, pixel_scale_arcsec=scale, method=method, kernel=kernel)
        else:
            _check_operator(operator, shape, scale, table.sizes["fibre"], method, psf is not None)
        lost = _check_outside(operator.coverage, table, policy)
        apply, n_blocks = _static_apply(operator), 1
        coverage, seeing_mode = operator.coverage, ("fused" if psf is not None else "none")
    attrs = {"input_pixel_scale_arcsec": scale, "overlap": method, "outside_policy": policy, "seeing": seeing_mode,
             "fibre_operator_blocks": int(n_blocks)}
    rss = _rss_dataset(cube, design, table, _fibre_data(cube, apply, lost), coverage, attrs, placement, psf, seed)
    return _with_effects(rss, refraction, exposure_conditions)


def _with_effects(rss: xr.Dataset, refraction: Any, conditions: Any) -> xr.Dataset:
    """The RSS with the per-exposure conditions' attrs and, under refraction, its per-channel ``x``, ``y``."""
    if conditions is not None:
        conditions.check(exposure_index(rss)[1])
        rss.attrs.update(conditions.to_attrs())
    return rss if refraction is None else refracted_positions(rss, refraction)


def _exposure_apply(
    cube: xr.Dataset, table: xr.Dataset, geometry: tuple, psf: Any, refraction: Any, conditions: Any,
    seeing_tolerance: float, operator: Any,
) -> tuple[Any, np.ndarray, np.ndarray, str, int]:
    """``apply``, lost fibres, coverage, the seeing mode and the number of operator blocks under refraction or
    per-exposure seeing (:mod:`rifs_xr.conditions`).

    One operator for the whole cube when nothing varies with channel (applied
    as a static operator), else one per block, the memory chunks cut at the
    block edges and every channel carrying its block's index.
    """
    shape, scale, method, policy = geometry
    if operator is not None:
        raise ValidationError("operator= cannot be combined with refraction= or exposure_conditions=; pass operator=None")
    family, block_of = exposure_operators(
        cube, table, _fibre_pixels(table, shape, scale), scale=scale, method=method, seeing=psf,
        refraction=refraction, conditions=conditions, seeing_tolerance=seeing_tolerance,
    )
    lost = _check_outside(family.coverage, table, policy)
    mode = "fused per exposure and channel block" if any(s is not None for s in family.seeings) else "none"
    if family.n_block == 1:
        return _static_apply(family.operator(0)), lost, family.coverage, mode, 1
    flux = cube["flux"]
    starts = np.flatnonzero(np.diff(block_of, prepend=-1))
    blocks = [slice(int(a), int(b)) for a, b in zip(starts, list(starts[1:]) + [block_of.size])]
    chunks = _intersect_chunks(flux.chunks[0] if flux.chunks else (flux.sizes["channel"],), blocks)
    index = xr.DataArray(block_of.astype(float), dims="channel", coords={"channel": cube["channel"]}).chunk({"channel": chunks})

    def apply(data: xr.DataArray, *, square: bool = False) -> xr.DataArray:
        kernel = family.apply_variance if square else family.apply
        return planes_to_rows(kernel, _channel_chunks(data, chunks), index, row_dim="fibre", n_rows=family.n_fibre)

    return apply, lost, family.coverage, mode, family.n_block


def _check_operator(op: Any, shape: tuple[int, int], scale: float, n_fibre: int, method: str, fused: bool) -> None:
    """Refuse an ``operator=`` that does not describe this cube and design."""
    if not isinstance(op, FibreOperator):
        raise ValidationError(f"operator must be a FibreOperator (from fibre_operator), got {type(op).__name__}")
    problems = []
    if tuple(op.grid) != tuple(shape):
        problems.append(f"grid {op.grid} (the cube is {shape})")
    if not np.isclose(op.pixel_scale_arcsec, scale, rtol=1e-12, atol=0.0):
        problems.append(f"pixel scale {op.pixel_scale_arcsec!r} arcsec (the cube's is {scale!r})")
    if op.n_fibre != n_fibre:
        problems.append(f"{op.n_fibre} fibres (the design has {n_fibre})")
    if op.overlap != method:
        problems.append(f"overlap={op.overlap!r} (asked for {method!r})")
    if bool(op.seeing_fused) != fused:
        problems.append(f"seeing_fused={op.seeing_fused} (seeing={'given' if fused else 'None'})")
    if problems:
        raise ValidationError(f"operator= does not match this observation: it has {'; '.join(problems)}")


def _static_apply(operator: FibreOperator) -> Any:
    """``apply(data, square=False)``: the operator (or its square) mapped over the channel blocks of ``data``."""

    def apply(data: xr.DataArray, *, square: bool = False) -> xr.DataArray:
        # the graph holds only the operator on the pixels it touches (or its square), built once here
        compact = operator.compact(square=square)
        return planes_to_rows(compact.apply, data, row_dim="fibre", n_rows=operator.n_fibre)

    return apply


def _varying_apply(cube: xr.Dataset, family: SeeingBlockOperators, psf: Any, seeing_tolerance: float) -> tuple[Any, int]:
    """``apply(data, square=False)`` under wavelength-dependent seeing, one operator per seeing block; the block count.

    The memory chunks are cut at the seeing-block edges and every channel
    carries its seeing block's mean wavelength, so the kernel of a chunk does
    not depend on where the memory chunks cut the seeing blocks.
    """
    flux = cube["flux"]
    if seeing_tolerance == 0:  # exact: one operator per channel
        blocks = [slice(k, k + 1) for k in range(cube.sizes["channel"])]
    else:
        blocks = psf.channel_blocks(cube["channel"].values, tolerance=seeing_tolerance)
    chunks = _intersect_chunks(flux.chunks[0] if flux.chunks else (flux.sizes["channel"],), blocks)
    channel_values = np.asarray(cube["channel"].values, dtype=float)
    starts = np.array([blk.start for blk in blocks], dtype=np.intp)
    lengths = np.array([blk.stop - blk.start for blk in blocks], dtype=np.intp)
    block_wave = np.repeat(np.add.reduceat(channel_values, starts) / lengths, lengths)
    wave = xr.DataArray(block_wave, dims="channel", coords={"channel": cube["channel"]}).chunk({"channel": chunks})

    def apply(data: xr.DataArray, *, square: bool = False) -> xr.DataArray:
        kernel = family.apply_variance if square else family.apply
        return planes_to_rows(kernel, _channel_chunks(data, chunks), wave, row_dim="fibre", n_rows=family.n_fibre)

    return apply, len(blocks)


def _channel_chunks(data: xr.DataArray, chunks: Any) -> xr.DataArray:
    """``data`` chunked along ``channel`` (a dask-backed array through :func:`~rifs_xr._plumbing.rechunk`)."""
    if not hasattr(data.data, "dask"):
        return data.chunk({"channel": chunks})
    return data.copy(data=rechunk(data.data, {data.get_axis_num("channel"): chunks}))


def _input_blocks(rows: xr.DataArray, cube: xr.Dataset) -> xr.DataArray:
    """Fibre rows cut into blocks finer than the input's (seeing or refraction blocks) merged back up to its blocks.

    The RSS is small (fibres x channels), so neighbouring blocks are merged
    (:func:`~rifs_xr._plumbing.merge_chunks_upto`, the input's block length
    as the limit): every later stage (LSF, noise, reconstruction) then runs
    one task per input block, not one per operator block -- under refraction
    tens of 16-20-channel blocks in the blue.  Results do not change (every
    stage is per channel).
    """
    if not hasattr(rows.data, "dask") or cube["flux"].chunks is None:
        return rows
    merged = merge_chunks_upto(rows.chunks[1], max(cube["flux"].chunks[0]))
    return rows if merged == rows.chunks[1] else rows.copy(data=rechunk(rows.data, {1: merged}))


def _fibre_data(cube: xr.Dataset, apply: Any, lost: np.ndarray) -> dict[str, Any]:
    """``flux`` (+ ``ivar``, ``mask``) of the fibres, ``(fibre, channel)``, in the input's float dtype."""
    flux = cube["flux"]
    out_dtype = output_dtype(flux.dtype)
    fibre_flux = _input_blocks(apply(flux).transpose("fibre", "channel"), cube)
    if np.any(lost):
        fibre_flux = fibre_flux.where(~xr.DataArray(lost, dims="fibre"))
    data_vars: dict[str, Any] = {"flux": fibre_flux.astype(out_dtype)}
    variance = None
    if "variance" in cube:
        variance = cube["variance"]
    elif "ivar" in cube:
        variance = variance_from_ivar(cube["ivar"])
    if variance is not None:
        fibre_var = _input_blocks(apply(variance, square=True).transpose("fibre", "channel"), cube)
        ivar = ivar_from_variance(fibre_var)
        if np.any(lost):
            ivar = ivar.where(~xr.DataArray(lost, dims="fibre"), 0.0)
        data_vars["ivar"] = ivar.astype(out_dtype)
    if "mask" in cube:
        touched = _input_blocks(apply(cube["mask"].astype(np.float64)).transpose("fibre", "channel"), cube)
        data_vars["mask"] = touched > 0
    return data_vars


def _rss_dataset(
    cube: xr.Dataset, design: Any, table: xr.Dataset, data_vars: dict[str, Any], coverage: np.ndarray,
    attrs: dict[str, Any], placement: Placement | None, psf: Any, seed: Any,
) -> xr.Dataset:
    """The RSS Dataset: fibre data, the fibre table's per-fibre coords, and the provenance attrs."""
    attrs = {
        "product": "rss",
        "channel_type": cube.attrs.get("channel_type"),
        "channel_units": cube.attrs.get("channel_units"),
        **attrs,
        "rifs_xr_version": __version__,
    }
    n_fibre = table.sizes["fibre"]
    coords = {
        "fibre": ("fibre", np.arange(n_fibre)),
        "channel": cube["channel"],
        "coverage": ("fibre", coverage, {"long_name": "fraction of the fibre core on the cube"}),
    }
    for name in table.variables:
        if name == "fibre" or name in coords:
            continue
        if table[name].dims == ("fibre",):
            coords[name] = ("fibre", table[name].values, dict(table[name].attrs))
    if placement is not None:
        attrs.update(placement.to_attrs())
    if psf is not None:
        attrs.update(psf.to_attrs())
    if hasattr(design, "to_attrs"):
        attrs.update(stage_attrs("design", design.to_attrs()))
    if seed is not None and isinstance(seed, (int, np.integer)):
        attrs["design_seed"] = int(seed)
    for key in ("galaxy_id", "r_half_kpc", "source", "pixel_scale_kpc"):
        if key in cube.attrs:
            attrs[f"input_{key}" if key != "galaxy_id" else key] = cube.attrs[key]
    rss = xr.Dataset(data_vars, coords=coords, attrs={k: v for k, v in attrs.items() if v is not None})
    for name in ("x", "y", "x_true", "y_true", "core_diameter"):
        if name in rss.variables:
            rss[name].attrs.setdefault("units", "arcsec")
    return rss


def _intersect_chunks(chunks: tuple[int, ...], blocks: list[slice]) -> tuple[int, ...]:
    """Chunk sizes whose boundaries are the union of the memory chunks' and the seeing blocks'."""
    edges = set(np.cumsum((0,) + tuple(chunks)).tolist())
    for block in blocks:
        edges.add(int(block.start))
        edges.add(int(block.stop))
    ordered = sorted(edges)
    return tuple(int(b - a) for a, b in zip(ordered[:-1], ordered[1:]) if b > a)
