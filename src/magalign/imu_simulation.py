r"""A simulated IMU tumbling in a uniform field: attitude, magnetometer, gyroscope, accelerometer.

The body's attitude (body to world, :mod:`magalign.attitude`) is given by its yaw, pitch and
roll (:func:`magalign.euler_to_matrix`), each a sum of sinusoids of random phases between 0.03
and 0.4 Hz, all three drifting so that the field is seen from every direction; the angular
rate :math:`\omega(t)` in the body frame follows exactly from the angles' rates (about
``rate_rms`` in RMS while it turns), so that every stream is exact at any instant. With
``rests`` the motion's clock stops that many times (:class:`_Clock`): the body eases into a
rest, holds still for ``rest_seconds`` and turns on from where it stopped.
Each stream is then

.. math::

    q_i = q(t_i) \cdot \epsilon_i, \qquad
    g_i = \omega(t_i) + b + n^g_i, \qquad
    a_i = R(t_i)^T (0, 0, g_0)_{ENU} + n^a_i, \qquad
    m_i = H^{-1} \big(R(t_i + \tau)^T m_E - o\big) + n^m_i ,

with :math:`t_i = i / f_s`: the attitude with an optional small random error
:math:`\epsilon_i`, the gyroscope (in the body frame) with a constant bias :math:`b`, the
accelerometer at rest (no linear acceleration), and the magnetometer misaligned by :math:`H`
(``body ≈ H @ magnetometer + offset``: what :func:`magalign.fit_to_attitude` estimates), its row
``i`` taken ``delay`` seconds after the others' (the sign of :class:`magalign.DelayFit`; a
magnetometer whose output lags shows a negative delay). Noises are white and Gaussian.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from magalign._validation import as_count, as_matrix, as_noise, as_positive
from magalign.rotation import euler_to_matrix

__all__ = ["DEFAULT_EARTH_FIELD", "REST_EASE_SECONDS", "ImuSimulation", "ImuTruth", "simulate_imu"]

DEFAULT_EARTH_FIELD = np.array([0.0, 25_000.0, -43_301.27])
"""A mid-latitude field as east, north, up, nT: 50,000 nT dipping 60° below the horizon."""

STANDARD_GRAVITY = 9.80665
"""m/s²."""

_FREQUENCIES = np.array([0.031, 0.067, 0.11, 0.17, 0.23, 0.31, 0.4])


@dataclass(frozen=True, eq=False)
class ImuTruth:
    """What :func:`simulate_imu` made its streams with.

    Attributes
    ----------
    matrix : numpy.ndarray
        ``H``, ``(3, 3)``: ``body ≈ H @ magnetometer + offset``.
    offset : numpy.ndarray
        ``o``, ``(3,)``, nT.
    delay : float
        The magnetometer's row ``i`` taken this many seconds after the other streams' row ``i``.
    gyro_bias : numpy.ndarray
        ``b``, ``(3,)``, rad/s.
    field : numpy.ndarray
        The world's field as east, north, up, ``(3,)``, nT.
    magnetometer_noise, gyro_noise, accel_noise, attitude_noise : float
        Standard deviations per axis: nT, rad/s, m/s², rad.
    """

    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    delay: float
    gyro_bias: NDArray[np.float64]
    field: NDArray[np.float64]
    magnetometer_noise: float
    gyro_noise: float
    accel_noise: float
    attitude_noise: float


@dataclass(frozen=True, eq=False)
class ImuSimulation:
    """The streams of :func:`simulate_imu`, one row per sample.

    Attributes
    ----------
    time : numpy.ndarray
        ``(N,)``, seconds.
    rate_hz : float
        Sampling rate, Hz.
    attitude : numpy.ndarray
        ``(N, 4)``, quaternions ``w, x, y, z``, body to ENU world.
    magnetometer : numpy.ndarray
        ``(N, 3)``, nT, in the magnetometer's frame.
    gyroscope : numpy.ndarray
        ``(N, 3)``, rad/s, in the body frame.
    accelerometer : numpy.ndarray
        ``(N, 3)``, m/s², in the body frame.
    angular_rate : numpy.ndarray
        ``(N, 3)``, the true body rate, rad/s.
    truth : ImuTruth
    """

    time: NDArray[np.float64]
    rate_hz: float
    attitude: NDArray[np.float64]
    magnetometer: NDArray[np.float64]
    gyroscope: NDArray[np.float64]
    accelerometer: NDArray[np.float64]
    angular_rate: NDArray[np.float64]
    truth: ImuTruth


REST_EASE_SECONDS = 0.4
"""How long the body takes to slow into a rest, and to start again after it, seconds."""


class _Clock:
    """The motion's clock ``u(t)``: it runs at ``speed`` but stops during the rests.

    Its pace ``du/dt = speed · s(t)`` has ``s = 0`` within a rest and eases to 1 over
    :data:`REST_EASE_SECONDS` by a raised cosine; ``u`` is its integral on a grid eight times
    finer than the samples, read between grid points linearly (an error of about
    ``h² |u''| / 8``: 1e-7 s of motion at 100 Hz).
    """

    def __init__(
        self, span: float, margin: float, rate_hz: float, speed: float, rests: int, hold: float
    ) -> None:
        self.speed = speed
        self.centres = span * (np.arange(rests) + 0.5) / max(rests, 1)
        self.half = 0.5 * hold
        step = 1.0 / (8.0 * rate_hz)
        self.grid = np.arange(-margin - step, span + margin + 2.0 * step, step)
        pace = self.pace(self.grid)
        self.values = np.concatenate([[0.0], np.cumsum(0.5 * (pace[1:] + pace[:-1]) * step)])
        self.values -= np.interp(0.0, self.grid, self.values)

    def pace(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """``du/dt`` at ``t``, ``(N,)``."""
        still = np.zeros_like(t)
        for centre in self.centres:
            x = (np.abs(t - centre) - self.half) / REST_EASE_SECONDS
            still = np.maximum(
                still, np.where(x <= 0.0, 1.0, 0.5 * (1.0 + np.cos(np.pi * np.clip(x, 0.0, 1.0))))
            )
        return np.asarray(self.speed * (1.0 - still), dtype=np.float64)

    def __call__(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """``u(t)``, seconds of motion, ``(N,)``."""
        return np.asarray(np.interp(t, self.grid, self.values), dtype=np.float64)


def simulate_imu(
    n: int,
    *,
    rate_hz: float = 100.0,
    misalignment: ArrayLike = (2.0, -1.0, 0.5),
    matrix: ArrayLike | None = None,
    offset: ArrayLike = (0.0, 0.0, 0.0),
    delay: float = 0.0,
    gyro_bias: ArrayLike = (0.0, 0.0, 0.0),
    field: ArrayLike = DEFAULT_EARTH_FIELD,
    rate_rms: float = 1.0,
    magnetometer_noise: float = 50.0,
    gyro_noise: float = 0.005,
    accel_noise: float = 0.02,
    attitude_noise: float = 0.0,
    rests: int = 0,
    rest_seconds: float = 2.0,
    rng: int | np.random.Generator | None = None,
) -> ImuSimulation:
    """Simulate an IMU tumbling in a uniform field (module notes).

    Parameters
    ----------
    n : int
        Samples.
    rate_hz : float, optional
        Sampling rate, Hz.
    misalignment : array_like, optional
        Euler angles ``alpha, beta, gamma`` of the magnetometer's rotation ``H`` into the
        body frame, degrees (:func:`magalign.euler_to_matrix`); ignored where ``matrix`` is
        given.
    matrix : array_like, optional
        A general ``H``, ``(3, 3)``.
    offset : array_like, optional
        ``o``, nT, ``(3,)``.
    delay : float, optional
        Seconds the magnetometer's rows are taken after the others'.
    gyro_bias : array_like, optional
        rad/s, ``(3,)``.
    field : array_like, optional
        The world's field as east, north, up, nT.
    rate_rms : float, optional
        RMS of the body's angular rate, rad/s.
    magnetometer_noise, gyro_noise, accel_noise, attitude_noise : float, optional
        Standard deviations per axis: nT, rad/s, m/s², and rad of a random rotation of each
        attitude.
    rests : int, optional
        Times the body is held still, spread evenly over the recording (between them it turns
        on where it stopped): for :func:`magalign.check_dip`.
    rest_seconds : float, optional
        How long each rest holds still, seconds (it slows into and out of it over
        :data:`REST_EASE_SECONDS` either side).
    rng : int or numpy.random.Generator, optional
        Seed or generator.

    Returns
    -------
    ImuSimulation
    """
    n = as_count(n, "n", minimum=2)
    rests = as_count(rests, "rests", minimum=0)
    rest_seconds = as_positive(rest_seconds, "rest_seconds", "a positive number of seconds")
    generator = np.random.default_rng(rng)
    if matrix is None:
        alpha, beta, gamma = np.asarray(misalignment, dtype=np.float64)
        h = euler_to_matrix(alpha, beta, gamma, degrees=True)
    else:
        h = as_matrix(matrix, "matrix")
    noises = {
        name: as_noise(value, name)
        for name, value in {
            "magnetometer_noise": magnetometer_noise,
            "gyro_noise": gyro_noise,
            "accel_noise": accel_noise,
            "attitude_noise": attitude_noise,
        }.items()
    }
    earth = np.asarray(field, dtype=np.float64).reshape(3)
    bias = np.asarray(gyro_bias, dtype=np.float64).reshape(3)
    o = np.asarray(offset, dtype=np.float64).reshape(3)

    # Euler angles (yaw, pitch, roll of the body) as sums of sinusoids, yaw and roll drifting
    # so that the field is seen from every direction; the rate follows exactly from them.
    phases = generator.uniform(0.0, 2.0 * np.pi, size=(3, _FREQUENCIES.size))
    amplitudes = generator.uniform(0.5, 1.0, size=(3, _FREQUENCIES.size)) / _FREQUENCIES
    amplitudes[1] *= 0.6  # pitch swings less than yaw and roll
    drift = generator.choice([-1.0, 1.0], size=3) * np.array([0.6, 0.6, 0.9])
    span = (n - 1) / rate_hz

    def euler(u: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """The angles at the motion's clock ``u`` (seconds of motion), and their rates in it."""
        argument = 2.0 * np.pi * _FREQUENCIES * u[:, None, None] + phases  # (N, 3, F)
        scale = 0.05 * amplitudes
        angles = np.sum(scale * np.sin(argument), axis=2) + drift * u[:, None]
        rates = np.sum(scale * 2.0 * np.pi * _FREQUENCIES * np.cos(argument), axis=2) + drift
        return angles, rates

    def motion(
        u: NDArray[np.float64], pace: NDArray[np.float64]
    ) -> tuple[Rotation, NDArray[np.float64]]:
        """Attitudes at the clock ``u``, and the body rate where the clock runs at ``pace``."""
        angles, rates = euler(u)
        rates = rates * pace[:, None]
        body_to_world = Rotation.from_matrix(euler_to_matrix(*angles.T))
        # euler_rate_matrix: the world-frame rate is T(angles) @ (Euler rates).
        a, b = angles[:, 0], angles[:, 1]
        columns = np.stack(
            [
                np.stack([np.zeros_like(a), np.zeros_like(a), np.ones_like(a)], axis=1),
                np.stack([-np.sin(a), np.cos(a), np.zeros_like(a)], axis=1),
                np.stack([np.cos(a) * np.cos(b), np.sin(a) * np.cos(b), -np.sin(b)], axis=1),
            ],
            axis=2,
        )
        world_rate = np.einsum("tij,tj->ti", columns, rates)
        return body_to_world, body_to_world.apply(world_rate, inverse=True)

    probe = np.linspace(0.0, max(span, 1.0), 4096)
    base = motion(probe, np.ones_like(probe))[1]
    speed = rate_rms / float(np.sqrt(np.mean(np.sum(np.square(base), axis=1))))
    clock = _Clock(span, abs(delay) + 2.0 / rate_hz, rate_hz, speed, rests, rest_seconds)

    time = np.arange(n) / rate_hz
    body_to_world, angular_rate = motion(clock(time), clock.pace(time))
    later = time + delay
    seen = motion(clock(later), clock.pace(later))[0].apply(earth, inverse=True)
    magnetometer = np.linalg.solve(h, (seen - o).T).T
    magnetometer += generator.normal(0.0, noises["magnetometer_noise"], size=(n, 3))
    gyroscope = angular_rate + bias + generator.normal(0.0, noises["gyro_noise"], size=(n, 3))
    accelerometer = body_to_world.apply(np.array([0.0, 0.0, STANDARD_GRAVITY]), inverse=True)
    accelerometer += generator.normal(0.0, noises["accel_noise"], size=(n, 3))
    if noises["attitude_noise"] > 0.0:
        errors = generator.normal(0.0, noises["attitude_noise"], size=(n, 3))
        body_to_world = body_to_world * Rotation.from_rotvec(errors)
    scalar_last = body_to_world.as_quat()
    attitude = scalar_last[:, [3, 0, 1, 2]]
    return ImuSimulation(
        time=time,
        rate_hz=float(rate_hz),
        attitude=attitude,
        magnetometer=magnetometer,
        gyroscope=gyroscope,
        accelerometer=accelerometer,
        angular_rate=angular_rate,
        truth=ImuTruth(
            matrix=h,
            offset=o,
            delay=float(delay),
            gyro_bias=bias,
            field=earth,
            magnetometer_noise=noises["magnetometer_noise"],
            gyro_noise=noises["gyro_noise"],
            accel_noise=noises["accel_noise"],
            attitude_noise=noises["attitude_noise"],
        ),
    )
