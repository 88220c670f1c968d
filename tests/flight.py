"""A simulated drone turned through a compass dance, with compasses that have every error.

The flight and the compasses are :func:`magalign.simulation.simulate_flight`'s and
:class:`magalign.simulation.FlightCompass`'s; here are the tests' names for them and two small
builders of a compass's truth.

Shared by the drone-log round trips and the comparison with the autopilots' own fitting tool.
The vehicle spins in yaw while it rolls through ±150° and pitches through ±70° (turned over, as
in a compass dance), so that the Earth's field sweeps every direction of the body; its motors
draw a current that rises and falls on a period of its own, so that the field the current makes
can be told from the Earth's.

A compass ``i`` mounted with the rotation ``mounting`` (body from sensor, ``v_body = mounting @
v_sensor``, as the autopilots rotate a reading) reads

    raw = distortion @ mounting.T @ b + offset + interference * current + noise,

with ``b = R(q).T @ earth`` the field in the body frame. Everything in nT.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from magalign.simulation import Flight, simulate_flight
from magalign.simulation import FlightCompass as SimulatedCompass

__all__ = ["EARTH_FIELD_NED", "PLACE", "Flight", "SimulatedCompass", "fly", "soft_iron", "turned"]

# A field like central Europe's (north, east, down), nT: IGRF near 52° N, 10° E.
EARTH_FIELD_NED = np.array([18_500.0, 1_000.0, 46_500.0])
# Where that field is, for logs that carry a GPS fix: latitude, longitude (degrees), metres.
PLACE = (52.4556, 10.5586, 80.0)


def fly(
    compasses: list[SimulatedCompass],
    *,
    seconds: float = 120.0,
    rate_hz: float = 25.0,
    rng: int = 0,
    earth: NDArray[np.float64] = EARTH_FIELD_NED,
) -> Flight:
    """Fly the compass dance of :func:`magalign.simulation.simulate_flight`."""
    return simulate_flight(compasses, seconds=seconds, rate_hz=rate_hz, field=earth, rng=rng)


def soft_iron(scales: tuple[float, float, float], skew: float) -> NDArray[np.float64]:
    """A symmetric soft-iron distortion: the scales on the diagonal, ``skew`` off it."""
    matrix = np.diag(scales)
    matrix[0, 1] = matrix[1, 0] = skew
    matrix[0, 2] = matrix[2, 0] = -0.5 * skew
    matrix[1, 2] = matrix[2, 1] = 0.3 * skew
    return matrix


def turned(yaw_degrees: float, extra_degrees: tuple[float, float, float]) -> NDArray[np.float64]:
    """A mounting: a yaw of the autopilot's list, then a small extra turn (roll, pitch, yaw)."""
    listed = Rotation.from_euler("Z", yaw_degrees, degrees=True)
    extra = Rotation.from_euler("XYZ", extra_degrees, degrees=True)
    return np.asarray((extra * listed).as_matrix())
