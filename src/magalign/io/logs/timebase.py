"""Streams on their own clocks put onto one: the instants of the first compass.

Compasses are carried over by the not-a-knot cubic spline of :func:`magalign.resample.resample`
(a turning field is smooth; the spline's error is of fourth order in the spacing), scalar
streams (current, throttle, position) by straight lines, the attitude by spherical linear
interpolation of its quaternion (the formula of ``scipy.spatial.transform.Slerp``). Nothing is
extrapolated: an instant outside a stream's span holds NaN for it, and is counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign.resample import resample

__all__ = ["OnBase", "compass_onto", "linear_onto", "slerp_onto"]

FloatArray = NDArray[np.float64]

# A cubic spline needs four samples (magalign.resample refuses fewer).
_SPLINE_SAMPLES = 4
# Below this angle between neighbouring quaternions (rad) slerp is linear to float64 rounding
# (the sine's relative error, angle**2 / 6, is under 1e-17).
_SMALL_ANGLE = 1e-8


@dataclass(frozen=True)
class OnBase:
    """A stream's values at the base instants, and what could not be given.

    Attributes
    ----------
    values : numpy.ndarray
        Shape ``(M,)`` or ``(M, k)``; NaN where outside the stream's span or unhealthy.
    outside : int
        Base instants before the stream's first sample or after its last.
    unhealthy : int
        Base instants (inside the span) next to a sample the firmware marked unhealthy.
    """

    values: FloatArray
    outside: int
    unhealthy: int


def _beyond(times: FloatArray, base: FloatArray) -> NDArray[np.bool_]:
    if times.size == 0:
        return np.ones(base.size, dtype=bool)
    beyond: NDArray[np.bool_] = (base < times[0]) | (base > times[-1])
    return beyond


def compass_onto(
    base: FloatArray,
    times: FloatArray,
    values: FloatArray,
    healthy: NDArray[np.bool_],
    *,
    is_base: bool = False,
) -> OnBase:
    """A compass's readings at the base instants.

    Parameters
    ----------
    base : numpy.ndarray
        Shape ``(M,)``, seconds, increasing.
    times, values, healthy : numpy.ndarray
        The compass's own instants ``(N,)`` (increasing), readings ``(N, 3)`` and health
        ``(N,)``.
    is_base : bool, optional
        The compass whose instants are ``base``: its readings as they are (unhealthy ones NaN).

    Returns
    -------
    OnBase
        A base instant next to an unhealthy sample (one of the two around it, or the sample at
        it) is NaN and counted as unhealthy; the spline runs through the healthy samples.
    """
    if is_base:
        result = values.astype(np.float64, copy=True)
        result[~healthy] = np.nan
        return OnBase(result, 0, int(np.count_nonzero(~healthy)))
    beyond = _beyond(times, base)
    result = np.full((base.size, 3), np.nan)
    good = healthy.astype(bool)
    inside = ~beyond
    after = np.clip(np.searchsorted(times, base, side="left"), 0, max(times.size - 1, 0))
    before = np.clip(np.searchsorted(times, base, side="right") - 1, 0, max(times.size - 1, 0))
    near_bad = inside & ~(good[before] & good[after]) if times.size else np.zeros_like(inside)
    usable = inside & ~near_bad
    if np.count_nonzero(good) >= _SPLINE_SAMPLES and usable.any():
        result[usable] = resample(times[good], values[good], base[usable], outside="nan")
    return OnBase(result, int(np.count_nonzero(beyond)), int(np.count_nonzero(near_bad)))


def linear_onto(base: FloatArray, times: FloatArray, values: FloatArray) -> OnBase:
    """A scalar (or each column of a vector) stream at the base instants, by straight lines."""
    beyond = _beyond(times, base)
    columns = values.reshape(values.shape[0], -1)
    result = np.full((base.size, columns.shape[1]), np.nan)
    if times.size:
        for index in range(columns.shape[1]):
            result[:, index] = np.interp(base, times, columns[:, index])
    result[beyond] = np.nan
    shaped = result[:, 0] if values.ndim == 1 else result
    return OnBase(shaped, int(np.count_nonzero(beyond)), 0)


def slerp_onto(base: FloatArray, times: FloatArray, quaternions: FloatArray) -> OnBase:
    """Quaternions ``(N, 4)`` (scalar first) at the base instants, by spherical interpolation.

    The formula of ``scipy.spatial.transform.Slerp`` (Shoemake 1985: the shorter arc between
    neighbouring samples at constant angular rate), evaluated here for all instants at once:
    scipy's composes rotation objects and is about twenty times slower on millions of rows.
    """
    beyond = _beyond(times, base)
    result = np.full((base.size, 4), np.nan)
    norms = np.linalg.norm(quaternions, axis=1)
    finite = np.isfinite(quaternions).all(axis=1) & (norms > 0)
    known_times = times[finite]
    known = quaternions[finite] / norms[finite, None]
    inside = ~beyond
    if known_times.size >= 2:
        inside &= (base >= known_times[0]) & (base <= known_times[-1])
    else:
        inside[:] = False
    if inside.any():
        at = base[inside]
        left = np.clip(np.searchsorted(known_times, at, side="right") - 1, 0, known_times.size - 2)
        span = known_times[left + 1] - known_times[left]
        fraction = (at - known_times[left]) / span
        start, end = known[left], known[left + 1]
        dot = np.einsum("ij,ij->i", start, end)
        end = np.where(dot[:, None] < 0, -end, end)  # the shorter arc
        dot = np.abs(dot)
        angle = np.arccos(np.clip(dot, -1.0, 1.0))
        small = angle < _SMALL_ANGLE
        sine = np.where(small, 1.0, np.sin(angle))
        weight_start = np.where(small, 1.0 - fraction, np.sin((1.0 - fraction) * angle) / sine)
        weight_end = np.where(small, fraction, np.sin(fraction * angle) / sine)
        wxyz = weight_start[:, None] * start + weight_end[:, None] * end
        wxyz /= np.linalg.norm(wxyz, axis=1)[:, None]
        # q and -q are the same turn: the scalar part is kept >= 0, one sign for every row.
        wxyz[wxyz[:, 0] < 0] *= -1.0
        result[inside] = wxyz
    return OnBase(result, int(np.count_nonzero(beyond)), 0)
