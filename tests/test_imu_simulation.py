"""The simulated tumbling IMU (imu_simulation.py): every stream is what its model says.

Checked without noise, against independent computations: the gyroscope's rate against the
attitude's own turning (finite rotations between samples), the magnetometer against the
field seen through the attitude at its delayed instant, the accelerometer against gravity.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

import magalign as ma
from magalign.attitude import field_in_body
from magalign.imu_simulation import STANDARD_GRAVITY, simulate_imu

QUIET = {"magnetometer_noise": 0.0, "gyro_noise": 0.0, "accel_noise": 0.0}


def test_the_rate_is_the_attitudes_own_turning():
    imu = simulate_imu(4000, rate_hz=200.0, rng=1, **QUIET)
    rotations = Rotation.from_quat(imu.attitude[:, [1, 2, 3, 0]])
    # R_t^T R_{t+1} = exp([ω dt]×) in the body frame: the midpoint rate, to second order.
    turned = (rotations[:-1].inv() * rotations[1:]).as_rotvec() * imu.rate_hz
    midpoint = 0.5 * (imu.angular_rate[:-1] + imu.angular_rate[1:])
    accelerations = np.diff(imu.angular_rate, axis=0) * imu.rate_hz
    # The difference is of order |ω| |ω̇| dt² / 12 and |ω̈| dt² / 8 per sample: bounded here by
    # the largest rates met, with a factor 10 of room.
    bound = 10.0 * np.max(np.abs(accelerations)) * (1.0 + np.max(np.abs(imu.angular_rate)))
    assert np.max(np.abs(turned - midpoint)) < bound / imu.rate_hz**2
    assert np.sqrt(np.mean(np.sum(imu.angular_rate**2, axis=1))) == pytest.approx(1.0, rel=0.2)


def test_the_magnetometer_sees_the_field_through_the_delayed_attitude():
    matrix = ma.euler_to_matrix(10.0, -20.0, 5.0, degrees=True) * 1.02
    delay = 0.013
    imu = simulate_imu(
        3000, matrix=matrix, offset=(100.0, -50.0, 20.0), delay=delay, rng=2, **QUIET
    )
    body = imu.magnetometer @ imu.truth.matrix.T + imu.truth.offset
    later = simulate_imu(
        3000, matrix=matrix, delay=0.0, rng=2, **QUIET
    )  # the same motion (same seed), not delayed
    assert np.allclose(imu.angular_rate, later.angular_rate)
    # At t + delay the body has turned on: the field it saw then, from the attitude's spline.
    times = imu.time + delay
    inside = times <= imu.time[-1]
    rotations = Rotation.from_quat(imu.attitude[:, [1, 2, 3, 0]])
    between = Slerp(imu.time, rotations)(times[inside])
    expected = between.apply(imu.truth.field, inverse=True)
    # Spherical interpolation between samples errs by about |ω|² dt² / 8 of the field.
    assert np.max(np.abs(body[inside] - expected)) < 50_000.0 * 9.0 / 8.0 / imu.rate_hz**2 * 10
    undelayed = field_in_body(imu.attitude, imu.truth.field)
    assert np.max(np.abs(body - undelayed)) > 100.0  # the delay is visible


def test_gyroscope_bias_accelerometer_and_attitude_noise():
    bias = np.array([0.01, -0.02, 0.005])
    imu = simulate_imu(2000, gyro_bias=bias, attitude_noise=0.001, rng=3, **QUIET)
    assert np.allclose(imu.gyroscope - imu.angular_rate, bias)
    assert np.allclose(np.linalg.norm(imu.accelerometer, axis=1), STANDARD_GRAVITY)
    exact = simulate_imu(2000, gyro_bias=bias, rng=3, **QUIET)
    turned = Rotation.from_quat(exact.attitude[:, [1, 2, 3, 0]]).inv() * Rotation.from_quat(
        imu.attitude[:, [1, 2, 3, 0]]
    )
    angles = turned.magnitude()
    # A rotation of N(0, σ²) per axis has an RMS angle of σ √3.
    assert np.sqrt(np.mean(angles**2)) == pytest.approx(0.001 * np.sqrt(3.0), rel=0.1)


def test_the_noise_is_as_stated():
    imu = simulate_imu(20_000, magnetometer_noise=80.0, gyro_noise=0.01, rng=4)
    quiet = simulate_imu(20_000, rng=4, **QUIET)
    assert np.std(imu.gyroscope - quiet.gyroscope) == pytest.approx(0.01, rel=0.03)
    assert np.std(imu.magnetometer - quiet.magnetometer) == pytest.approx(80.0, rel=0.03)


def test_the_field_is_seen_from_every_direction():
    imu = simulate_imu(6000, rng=5)
    seen = field_in_body(imu.attitude, imu.truth.field)
    directions = seen / np.linalg.norm(seen, axis=1, keepdims=True)
    # Evenly over the sphere the second moment is I/3: the least-seen direction keeps a third
    # of that at least.
    assert np.linalg.eigvalsh(directions.T @ directions / len(directions))[0] > 1.0 / 9.0


def test_rests_hold_the_body_still_and_then_it_turns_on():
    imu = simulate_imu(6000, rests=4, rest_seconds=1.5, rng=6, **QUIET)
    still = np.linalg.norm(imu.angular_rate, axis=1) == 0.0
    # Four rests of 1.5 s at 100 Hz: 150 rows each, held exactly still.
    assert np.count_nonzero(still) == pytest.approx(4 * 150, abs=4 * 2)
    rotations = Rotation.from_quat(imu.attitude[:, [1, 2, 3, 0]])
    assert (
        np.max((rotations[1:] * rotations[:-1].inv()).magnitude()[still[1:] & still[:-1]]) < 1e-12
    )
    # Between the rests it turns as fast as without them, and from where it stopped.
    moving = np.linalg.norm(imu.angular_rate, axis=1) > 0.1
    assert np.sqrt(np.mean(np.sum(imu.angular_rate[moving] ** 2, axis=1))) > 0.8
    # The gyroscope's rate is still the attitude's turning across a rest's edges.
    turned = (rotations[:-1].inv() * rotations[1:]).as_rotvec() * imu.rate_hz
    midpoint = 0.5 * (imu.angular_rate[:-1] + imu.angular_rate[1:])
    assert np.max(np.abs(turned - midpoint)) < 0.01
    with pytest.raises(ValueError, match="rest_seconds"):
        simulate_imu(100, rests=2, rest_seconds=0.0)
