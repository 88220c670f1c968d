"""The field's dip at an accelerometer's rests (magalign.estimators.gravity).

Simulated rests: the sensor held still in several orientations, moving in between, with white
noise (or a magnetometer whose samples are repeated, as an upsampled stream's are). The checks:
the dips are the field's true dip within their stated errors (their z-scores have unit mean
square over seeds, and the spread's statistic the chi-square's mean), a misaligned magnetometer
spreads the dip and its alignment removes the spread, a disturbance in one rest is named, and
too few rests are refused in one line.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

import magalign as ma
from magalign.calibration.body import BodyAlignment
from magalign.errors import DegenerateDataError
from magalign.estimators.gravity import check_dip, dip_angles

RATE_HZ = 100.0
GRAVITY = 9.80665
FIELD_ENU = np.array([0.0, 25_000.0, -43_301.27])  # 50,000 nT, 60° below the horizon
TRUE_DIP = 60.0
REST_ROWS = 150  # 1.5 s of rest, beyond rest_seconds = 0.5
MOVING_ROWS = 80
MAGNETOMETER_NOISE = 50.0  # nT
ACCEL_NOISE = 0.02  # m/s²


def still_recording(
    rng: np.random.Generator,
    rests: int = 6,
    *,
    misalignment: np.ndarray | None = None,
    disturbance: tuple[int, np.ndarray] | None = None,
    repeat: int = 1,
    level: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Magnetometer, accelerometer, gyroscope, and the rests' rows, of a sensor held still.

    ``misalignment``: H with body = H @ magnetometer. ``disturbance``: (rest, field added in
    the body frame, nT). ``repeat``: each magnetometer sample held for that many rows.
    ``level``: every rest flat, only the heading changes.
    """
    if level:
        orientations = Rotation.from_euler("z", rng.uniform(0, 360, (rests, 1)), degrees=True)
    else:
        orientations = Rotation.random(rests, random_state=rng)
    matrix = np.eye(3) if misalignment is None else misalignment
    magnetometer, accelerometer, gyroscope, rows = [], [], [], []
    start = 0
    for index, orientation in enumerate(orientations):
        moving = rng.normal(0.0, 3.0, size=(MOVING_ROWS, 3)) + np.array([0.0, 0.0, GRAVITY])
        accelerometer.append(moving)
        magnetometer.append(rng.normal(0.0, 20_000.0, size=(MOVING_ROWS, 3)))
        gyroscope.append(rng.normal(0.0, 2.0, size=(MOVING_ROWS, 3)))
        start += MOVING_ROWS
        body_field = orientation.apply(FIELD_ENU, inverse=True)
        if disturbance is not None and disturbance[0] == index:
            body_field = body_field + disturbance[1]
        up = orientation.apply([0.0, 0.0, GRAVITY], inverse=True)
        accelerometer.append(up + rng.normal(0.0, ACCEL_NOISE, size=(REST_ROWS, 3)))
        samples = -(-REST_ROWS // repeat)
        noise = rng.normal(0.0, MAGNETOMETER_NOISE, size=(samples, 3))
        noise = np.repeat(noise, repeat, axis=0)[:REST_ROWS]
        magnetometer.append(np.linalg.solve(matrix, body_field) + noise)
        gyroscope.append(rng.normal(0.0, 0.005, size=(REST_ROWS, 3)))
        rows.append((start, start + REST_ROWS))
        start += REST_ROWS
    tail = rng.normal(0.0, 3.0, size=(MOVING_ROWS, 3))
    accelerometer.append(tail + np.array([0.0, 0.0, GRAVITY]))
    magnetometer.append(rng.normal(0.0, 20_000.0, size=(MOVING_ROWS, 3)))
    gyroscope.append(rng.normal(0.0, 2.0, size=(MOVING_ROWS, 3)))
    return np.vstack(magnetometer), np.vstack(accelerometer), np.vstack(gyroscope), rows


def rotation_alignment(matrix: np.ndarray) -> ma.Alignment:
    return ma.Alignment(
        matrix=matrix,
        offset=np.zeros(3),
        model="rotation",
        method="lstsq",
        n_samples=1000,
        residual_rms=np.zeros(3),
        covariance=None,
        condition_number=1.0,
        degrees_of_freedom=997,
    )


def test_dip_sign_and_value():
    up = np.array([0.0, 0.0, GRAVITY])
    assert float(dip_angles(FIELD_ENU, up)) == pytest.approx(TRUE_DIP, abs=1e-4)
    assert float(dip_angles(-FIELD_ENU, up)) == pytest.approx(-TRUE_DIP, abs=1e-4)
    # Any common rotation leaves it.
    turn = Rotation.from_rotvec([0.3, -1.0, 2.0])
    assert float(dip_angles(turn.apply(FIELD_ENU), turn.apply(up))) == pytest.approx(
        float(dip_angles(FIELD_ENU, up)), abs=1e-10
    )


def test_the_rests_are_found_where_they_are():
    magnetometer, accelerometer, gyroscope, rows = still_recording(np.random.default_rng(1))
    check = check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ, gyroscope=gyroscope)
    assert check.rests == len(rows)
    # An eighth of the window (0.5 s, 50 rows) is left out at either end.
    edge = 50 // 8
    assert np.all(check.starts - [a for a, _ in rows] == edge)
    assert np.all(check.stops - [b for _, b in rows] == -edge)
    assert check.gravity == pytest.approx(GRAVITY, rel=1e-3)
    assert check.raw_dip_degrees is None
    assert check.raw_spread_degrees is None


@pytest.mark.parametrize("repeat", [1, 3])
def test_the_dips_and_their_errors_are_right_over_seeds(repeat):
    # repeat=3: an upsampled magnetometer, whose noise is correlated over 3 rows: the batch
    # means see it, the white-noise error would be sqrt(3) too small.
    seeds = 150
    z_squares, statistics, freedoms = [], [], []
    for seed in range(seeds):
        magnetometer, accelerometer, _, rows = still_recording(
            np.random.default_rng(100 + seed), repeat=repeat
        )
        check = check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ)
        assert check.rests == len(rows)
        z_squares.extend(np.square((check.dip_degrees - TRUE_DIP) / check.stderr_degrees))
        statistics.append(check.chi_square)
        freedoms.append(check.degrees_of_freedom)
    # Each z² has mean 1 (slightly more: the pooled variance has about 60 degrees of freedom,
    # E = nu / (nu - 2)), and variance about 2: 4 standard errors of the mean of 900.
    count = len(z_squares)
    assert np.mean(z_squares) == pytest.approx(1.03, abs=4 * np.sqrt(2.0 / count) + 0.02)
    # The spread's statistic: chi-square with k - 1 = 5 degrees of freedom, mean 5, variance 10.
    assert np.mean(statistics) == pytest.approx(
        np.mean(freedoms) * 1.03, abs=4 * np.sqrt(2 * 5 / seeds) + 0.1
    )
    # Its p-values are uniform: about 1% below 0.01.
    p_values = chi2.sf(statistics, freedoms)
    assert np.mean(p_values < 0.01) <= 0.01 + 4 * np.sqrt(0.01 * 0.99 / seeds)


def test_a_misalignment_spreads_the_dip_and_the_alignment_removes_it():
    misalignment = ma.euler_to_matrix(3.0, -2.0, 1.5, degrees=True)
    magnetometer, accelerometer, gyroscope, _ = still_recording(
        np.random.default_rng(7), misalignment=misalignment
    )
    raw = check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ, gyroscope=gyroscope)
    assert not raw.explained_by_noise
    assert raw.disturbed_rest is None
    assert "misalignment" in raw.summary()
    # A turn of about 3.9° moves the dip by up to that much, by an amount that changes with
    # the orientation.
    assert 0.5 < raw.spread_degrees < 4.0
    aligned = check_dip(
        magnetometer,
        accelerometer,
        rate_hz=RATE_HZ,
        gyroscope=gyroscope,
        alignment=rotation_alignment(misalignment),
    )
    assert aligned.explained_by_noise, aligned.summary()
    assert aligned.raw_spread_degrees == pytest.approx(raw.spread_degrees)
    assert aligned.spread_degrees < 0.1 * raw.spread_degrees
    assert np.all(np.abs(aligned.dip_degrees - TRUE_DIP) < 5 * aligned.stderr_degrees)
    assert "without the alignment" in aligned.summary()
    # A body alignment (to the IMU's frame) is applied the same way.
    body = BodyAlignment(
        alignment=rotation_alignment(misalignment),
        reference="attitude",
        parameter_names=("alpha", "beta", "gamma"),
        parameters=ma.matrix_to_euler(misalignment),
        covariance=None,
        covariance_kind="independent",
        effective_samples=1000.0,
        n_samples=1000,
        residual_rms=np.zeros(3),
        residual_unit="nT",
    )
    through_body = check_dip(
        magnetometer, accelerometer, rate_hz=RATE_HZ, gyroscope=gyroscope, alignment=body
    )
    np.testing.assert_allclose(through_body.dip_degrees, aligned.dip_degrees, rtol=1e-12)
    assert "the spread is noise, alignment and field consistent" in aligned.summary()


def test_a_tilt_of_the_magnetometer_shows_on_a_level_table():
    # Headings changed on a level table turn the field about up: a tilt of the magnetometer
    # to the accelerometer moves the dip by up to the tilt.
    tilt = ma.euler_to_matrix(0.0, 2.0, 0.0, degrees=True)
    magnetometer, accelerometer, _, _ = still_recording(
        np.random.default_rng(8), misalignment=tilt, level=True
    )
    check = check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ)
    assert check.up_span_degrees < 1.0
    assert check.field_span_degrees > 30.0
    assert not check.explained_by_noise


def test_a_disturbance_in_one_rest_is_named():
    # 1000 nT added at the fourth rest: a dip moved by about a degree.
    magnetometer, accelerometer, gyroscope, rows = still_recording(
        np.random.default_rng(11), disturbance=(3, np.array([600.0, -500.0, 800.0]))
    )
    check = check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ, gyroscope=gyroscope)
    assert not check.explained_by_noise
    assert check.disturbed_rest == 3
    assert abs(check.z_scores[3]) > 10.0
    assert abs(check.starts[3] - rows[3][0]) < 10
    assert f"rows {check.starts[3]}-{check.stops[3]}" in check.summary()
    assert "disturbance" in check.summary()


def test_a_rest_that_turns_is_no_rest():
    magnetometer, accelerometer, gyroscope, rows = still_recording(np.random.default_rng(12))
    turning = gyroscope.copy()
    a, b = rows[2]
    turning[a:b] += [0.0, 0.0, 0.3]  # 17°/s about the vertical: still to the accelerometer
    assert check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ).rests == len(rows)
    check = check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ, gyroscope=turning)
    assert check.rests == len(rows) - 1
    assert a not in check.starts


def test_too_few_rests_are_refused_in_one_line():
    magnetometer, accelerometer, _, _ = still_recording(np.random.default_rng(13), rests=2)
    with pytest.raises(DegenerateDataError) as caught:
        check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ)
    message = str(caught.value)
    assert "\n" not in message
    assert "found 2 rest(s)" in message
    assert "rest_seconds=0.5" in message
    assert "hold the sensor still in several orientations" in message
    # Rests shorter than rest_seconds are not rests.
    magnetometer, accelerometer, _, _ = still_recording(np.random.default_rng(14))
    with pytest.raises(DegenerateDataError, match="found 0 rest"):
        check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ, rest_seconds=2.0)


def test_bad_inputs_are_refused():
    magnetometer, accelerometer, _, _ = still_recording(np.random.default_rng(15), rests=3)
    with pytest.raises(ValueError, match="rate_hz"):
        check_dip(magnetometer, accelerometer, rate_hz=0.0)
    with pytest.raises(ValueError, match="rest_seconds"):
        check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ, rest_seconds=-1.0)
    with pytest.raises(ValueError, match="significance"):
        check_dip(magnetometer, accelerometer, rate_hz=RATE_HZ, significance=1.5)
    with pytest.raises(ValueError, match="rows"):
        check_dip(magnetometer[:-1], accelerometer, rate_hz=RATE_HZ)
