"""The Earth's field where and when a log was flown: IGRF at its first good GPS fix."""

from __future__ import annotations

import datetime as dt
import os
from dataclasses import dataclass

import numpy as np

from magalign.io.logs.content import GpsFixes

__all__ = ["FieldAtFix", "first_fix", "log_field"]


@dataclass(frozen=True)
class FieldAtFix:
    """The first good GPS fix of a log, and the IGRF field's magnitude there.

    Attributes
    ----------
    latitude, longitude : float
        Degrees.
    altitude : float
        Metres above mean sea level, as the receiver gives it (the field changes by about
        0.03 nT per metre of height, so the geoid's tens of metres do not matter).
    date : datetime.date
        The fix's UTC date.
    time_s : float
        The fix's time on the log's clock, seconds.
    magnitude_nt : float
        ``|B|`` of the IGRF main field there and then, nT
        (:func:`magalign.geomagnetic.field_magnitude`).
    """

    latitude: float
    longitude: float
    altitude: float
    date: dt.date
    time_s: float
    magnitude_nt: float


def first_fix(gps: GpsFixes | None) -> tuple[float, float, float, dt.date, float] | None:
    """``(latitude, longitude, altitude, date, time_s)`` of the first 3D fix with a UTC time."""
    if gps is None:
        return None
    good = (
        gps.fix_3d
        & np.isfinite(gps.latitude)
        & np.isfinite(gps.longitude)
        & np.isfinite(gps.altitude)
        & np.isfinite(gps.utc_seconds)
        & ((gps.latitude != 0) | (gps.longitude != 0))
    )
    if not good.any():
        return None
    index = int(np.argmax(good))
    date = dt.datetime.fromtimestamp(float(gps.utc_seconds[index]), tz=dt.UTC).date()
    return (
        float(gps.latitude[index]),
        float(gps.longitude[index]),
        float(gps.altitude[index]),
        date,
        float(gps.times[index]),
    )


def log_field(path: str | os.PathLike[str]) -> FieldAtFix | None:
    """The IGRF field's magnitude at a log's first good GPS fix (3D, finite, with a UTC date).

    Parameters
    ----------
    path : str or os.PathLike
        An ArduPilot DataFlash log (``.bin``) or a PX4 ULog (``.ulg``).

    Returns
    -------
    FieldAtFix or None
        None where the log holds no such fix.

    Raises
    ------
    ValueError
        For a file that is not a readable log; a date outside the IGRF model's years, or the
        model's package missing (:func:`magalign.geomagnetic.field_magnitude`).
    """
    from magalign.geomagnetic import field_magnitude
    from magalign.io.logs.table import read_content

    fix = first_fix(read_content(path).gps)
    if fix is None:
        return None
    latitude, longitude, altitude, date, time_s = fix
    magnitude = field_magnitude(latitude, longitude, altitude, date)
    return FieldAtFix(latitude, longitude, altitude, date, time_s, float(magnitude))
