"""LOSVD moments of binned line-of-sight velocity distributions (numpy kernel).

Implements equations 1-3 of Bottrell & Hani (2022, MNRAS 514, 2821): for
masses ``m_k`` in velocity channels with centres ``v_k``

.. math::

    V_1 = \\sum_k m_k, \\qquad V_2 = \\sum_k m_k^2, \\qquad
    \\bar v = \\frac{\\sum_k m_k v_k}{V_1}, \\qquad
    \\sigma^2 = \\frac{V_1}{V_1^2 - V_2} \\sum_k m_k (v_k - \\bar v)^2 .

The ``V_1 / (V_1^2 - V_2)`` factor is the unbiased weighted variance with
"reliability" weights ``m_k``; it does not depend on the units of ``m``, and
tends to ``1 / V_1`` only when the mass is spread over many channels.

This module is plain numpy (no xarray or dask); the lazy xarray front end is
:func:`rifs_xr.moments.moments`.
"""

from __future__ import annotations

import numpy as np

from ..errors import ValidationError

__all__ = ["losvd_moments"]


def losvd_moments(
    mass: np.ndarray, velocity: np.ndarray, *, axis: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zeroth moment, mean velocity and dispersion of binned LOSVDs.

    Accumulates in float64 and evaluates the second moment in two passes
    (mean first, then squared deviations), so the result is accurate even
    when the mean velocity is far from zero.

    Parameters
    ----------
    mass : array_like
        Mass (or flux) per velocity channel, any shape; the channel axis is
        ``axis``.  Units are free (e.g. Msun); ``v1`` has the same units.
    velocity : array_like
        1-D channel-centre velocities in km s-1, length ``mass.shape[axis]``.
    axis : int, optional
        Channel axis of ``mass`` (default 0, the cube convention
        ``(channel, y, x)``).

    Returns
    -------
    v1 : numpy.ndarray
        ``V1 = sum_k m_k`` (float64), shape of ``mass`` without ``axis``.
        Zero where there is no mass; never replaced by NaN.
    vbar : numpy.ndarray
        Mass-weighted mean velocity in km s-1; NaN where ``V1 <= 0``.
    sigma : numpy.ndarray
        Dispersion in km s-1 (paper eq. 3); NaN where ``V1 <= 0``, where
        ``V1**2 - V2 <= 0`` (all mass in one channel) or where the weighted
        variance is negative (possible only with negative masses).
        NaN in ``mass`` propagates to all three outputs.

    Raises
    ------
    ValidationError
        If ``velocity`` is not 1-D, not finite, or its length differs from
        ``mass.shape[axis]``, or if ``axis`` is out of range.

    Examples
    --------
    >>> v1, vbar, sigma = losvd_moments([1.0, 2.0, 1.0], [-10.0, 0.0, 10.0])
    >>> float(v1), float(vbar), round(float(sigma), 6)
    (4.0, 0.0, 8.944272)
    """
    m = np.asarray(mass, dtype=np.float64)
    v = np.asarray(velocity, dtype=np.float64)
    if m.ndim == 0:
        raise ValidationError(
            "mass must have at least one (channel) axis, got a scalar; pass an array of mass per channel"
        )
    if not -m.ndim <= axis < m.ndim:
        raise ValidationError(
            f"axis={axis!r} is out of range for mass with shape {m.shape}; use an axis in [{-m.ndim}, {m.ndim - 1}]"
        )
    if v.ndim != 1 or v.shape[0] != m.shape[axis]:
        raise ValidationError(
            f"velocity must be 1-D with length mass.shape[{axis}] = {m.shape[axis]}, got shape {v.shape};"
            " pass the channel-centre velocities (km s-1) of the channel axis"
        )
    if not np.all(np.isfinite(v)):
        raise ValidationError("velocity must be finite; remove NaN or inf channel velocities")

    m = np.moveaxis(m, axis, 0)
    vv = v.reshape((-1,) + (1,) * (m.ndim - 1))

    v1 = m.sum(axis=0)
    v2 = np.square(m).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        has = v1 > 0
        safe_v1 = np.where(has, v1, 1.0)
        vbar = np.where(has, (m * vv).sum(axis=0) / safe_v1, np.nan)
        # second pass: squared deviations from the mean
        dev2 = (m * np.square(vv - np.where(has, vbar, 0.0))).sum(axis=0)
        den = np.square(v1) - v2
        ok = has & (den > 0)
        var = np.where(ok, v1 * dev2 / np.where(ok, den, 1.0), np.nan)
        ok &= var >= 0
        sigma = np.where(ok, np.sqrt(np.where(ok, var, 0.0)), np.nan)
    return v1, vbar, sigma
