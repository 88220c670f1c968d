"""The local field from a geomagnetic model (IGRF): its magnitude, or its east, north, up.

An intrinsic calibration scales each sensor so that the calibrated magnitude equals the local
field. Where it has not been measured, the International Geomagnetic Reference Field gives it
from a location and a date to within a few hundred nT away from local anomalies [1]_. The model
comes from the optional package ``ppigrf``, which carries its coefficients (install
``magalign[igrf]``); nothing is downloaded at run time.

References
----------
.. [1] P. Alken et al., "International Geomagnetic Reference Field: the thirteenth
   generation", Earth, Planets and Space 73, 49 (2021).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import io

import numpy as np
from numpy.typing import NDArray

from magalign.errors import option

__all__ = ["field_magnitude", "field_vector"]


def field_vector(
    latitude: float, longitude: float, altitude: float, date: dt.date | str
) -> NDArray[np.float64]:
    """The IGRF main field at a place and date as east, north, up, nT, ``(3,)``.

    Parameters
    ----------
    latitude, longitude : float
        Geodetic coordinates, degrees (north and east positive).
    altitude : float
        Height above the WGS-84 ellipsoid, metres.
    date : datetime.date or str
        The date, or ``"YYYY-MM-DD"``.

    Returns
    -------
    numpy.ndarray
        ``(east, north, up)`` in nT, geodetic (the local horizontal and vertical of the
        ellipsoid); the field dips below the horizon (``up < 0``) in the northern hemisphere.

    Raises
    ------
    ValueError
        For coordinates out of range, a malformed date, a date outside the model's validity
        (the model's own range, named in the message; no extrapolation), or the model package
        missing.
    """
    if not (-90.0 <= latitude <= 90.0 and -180.0 <= longitude <= 360.0):
        raise ValueError(
            f"Expected latitude in [-90, 90] and longitude in [-180, 360] degrees, got "
            f"{latitude}, {longitude}."
        )
    if not np.isfinite(altitude) or not -1e4 <= altitude <= 6e5:
        raise ValueError(
            f"Expected an altitude in metres between -10 km and 600 km, got {altitude}."
        )
    if isinstance(date, str):
        try:
            date = dt.date.fromisoformat(date)
        except ValueError:
            raise ValueError(f"Expected a date as YYYY-MM-DD, got {date!r}.") from None
    try:
        import ppigrf
    except ImportError:
        raise ValueError(
            "A field from a location and date needs the IGRF model: "
            "pip install 'magalign[igrf]' (or give the field magnitude in nT)."
        ) from None
    from ppigrf.ppigrf import read_shc

    # The model's own coefficient file states the years it holds; beyond them it extrapolates.
    coefficients, _ = read_shc()
    first, last = coefficients.index[0].date(), coefficients.index[-1].date()
    if not first <= date <= last:
        raise ValueError(
            f"The IGRF model holds dates from {first} to {last}; got {date.isoformat()} "
            f"(give the field magnitude in nT with {option('field')} instead)."
        )
    # The package prints its warnings to standard output, which carries only results.
    with contextlib.redirect_stdout(io.StringIO()):
        east, north, up = ppigrf.igrf(
            longitude, latitude, altitude / 1000.0, dt.datetime(date.year, date.month, date.day)
        )
    vector = np.array([np.asarray(part, dtype=np.float64).squeeze() for part in (east, north, up)])
    if not np.all(np.isfinite(vector)):
        raise ValueError(f"The IGRF model gives no field at {latitude}, {longitude} on {date}.")
    return vector


def field_magnitude(
    latitude: float, longitude: float, altitude: float, date: dt.date | str
) -> float:
    """Magnitude of the IGRF main field at a place and date, nT.

    Parameters
    ----------
    latitude, longitude : float
        Geodetic coordinates, degrees (north and east positive).
    altitude : float
        Height above the WGS-84 ellipsoid, metres.
    date : datetime.date or str
        The date, or ``"YYYY-MM-DD"``.

    Returns
    -------
    float
        ``|B|`` in nT (of :func:`field_vector`).

    Raises
    ------
    ValueError
        As for :func:`field_vector`.
    """
    return float(np.linalg.norm(field_vector(latitude, longitude, altitude, date)))
