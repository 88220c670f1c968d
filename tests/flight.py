"""A simulated drone turned through a compass dance, with compasses that have every error.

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

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

# A field like central Europe's (north, east, down), nT: IGRF near 52° N, 10° E.
EARTH_FIELD_NED = np.array([18_500.0, 1_000.0, 46_500.0])
# Where that field is, for logs that carry a GPS fix: latitude, longitude (degrees), metres.
PLACE = (52.4556, 10.5586, 80.0)


@dataclass(frozen=True)
class SimulatedCompass:
    """The truth of one compass: ``raw = distortion @ mounting.T @ b + offset + k * current``."""

    name: str
    mounting: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    distortion: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    offset: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    interference: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    noise: float = 30.0

    def read(
        self,
        body_field: NDArray[np.float64],
        current: NDArray[np.float64],
        rng: np.random.Generator,
    ) -> NDArray[np.float64]:
        """Raw readings, nT, shape ``(N, 3)``."""
        clean = body_field @ (self.distortion @ self.mounting.T).T + self.offset
        clean = clean + current[:, None] * self.interference
        return clean + rng.normal(0.0, self.noise, size=clean.shape)

    def body_from_raw(
        self, raw: NDArray[np.float64], current: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The body field a perfect calibration gives from raw readings, nT."""
        corrected = raw - self.offset - current[:, None] * self.interference
        return corrected @ np.linalg.inv(self.distortion).T @ self.mounting.T


@dataclass(frozen=True)
class Flight:
    """A simulated flight: time, attitude, current, the body field, each compass's raw readings."""

    time: NDArray[np.float64]
    attitude: Rotation
    current: NDArray[np.float64]
    throttle: NDArray[np.float64]
    body_field: NDArray[np.float64]
    raw: dict[str, NDArray[np.float64]]
    compasses: dict[str, SimulatedCompass]

    @property
    def euler_degrees(self) -> NDArray[np.float64]:
        """Roll, pitch, yaw in degrees (yaw in [0, 360)), shape ``(N, 3)``."""
        yaw, pitch, roll = self.attitude.as_euler("ZYX", degrees=True).T
        return np.column_stack([roll, pitch, np.mod(yaw, 360.0)])


def fly(
    compasses: list[SimulatedCompass],
    *,
    seconds: float = 120.0,
    rate_hz: float = 25.0,
    rng: int = 0,
    earth: NDArray[np.float64] = EARTH_FIELD_NED,
) -> Flight:
    """Fly the compass dance and read every compass at ``rate_hz``.

    The yaw turns at 30°/s, roll swings through ±150° and pitch ±70° on periods of 23 s and 37 s
    (the vehicle is turned over, as in a compass dance), and
    the current rises from 4 A to 34 A and back on a period of 17 s (throttle follows it).
    """
    generator = np.random.default_rng(rng)
    time = np.arange(0.0, seconds, 1.0 / rate_hz)
    yaw = 30.0 * time
    roll = 150.0 * np.sin(2 * np.pi * time / 23.0)
    pitch = 70.0 * np.sin(2 * np.pi * time / 37.0 + 0.7)
    attitude = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]), degrees=True)
    throttle = 0.35 + 0.3 * np.sin(2 * np.pi * time / 17.0)
    current = 4.0 + 30.0 * (throttle - 0.05) / 0.6
    body_field = attitude.inv().apply(earth)
    raw = {compass.name: compass.read(body_field, current, generator) for compass in compasses}
    return Flight(
        time=time,
        attitude=attitude,
        current=current,
        throttle=throttle,
        body_field=body_field,
        raw=raw,
        compasses={compass.name: compass for compass in compasses},
    )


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
