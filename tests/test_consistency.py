"""Naming the bad compass: pairwise angles and scales, headings against an attitude."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magalign.estimators.consistency import (
    ANGLE_LIMIT_DEGREES,
    compare_compasses,
    compare_headings,
    rotation_vector_covariance,
    tilt_compensated_heading,
)
from magalign.rotation import euler_to_matrix

FIELD_NT = np.array([20_000.0, 1_000.0, 45_000.0])
"""A mid-latitude field, NED, nT."""

NOISE_NT = 50.0
"""Per-axis noise of a hobby compass (about 0.5 mGauss)."""

ROWS = 3000

ANGLE_TOLERANCE_DEGREES = 0.05
"""Far above the pair angle's standard error here (about 0.002°: 50 nT over 50,000 nT over
√3000 rows), far below the 12° injected."""


def body_field(rows: int, seed: int) -> tuple[np.ndarray, Rotation]:
    attitudes = Rotation.random(rows, random_state=seed)
    return attitudes.inv().apply(FIELD_NT), attitudes


def noisy(values: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return values + rng.normal(0.0, NOISE_NT, values.shape)


def three_compasses(bad_degrees: float, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    body, _ = body_field(ROWS, seed)
    turn = Rotation.from_euler("z", bad_degrees, degrees=True).as_matrix()
    return {
        "compass1": noisy(body, rng),
        # Soft iron and an offset do not make a compass disagree: only its rotation and scale.
        "compass2": noisy(body @ np.diag([1.02, 0.99, 0.99]).T + [300.0, -200.0, 100.0], rng),
        "compass3": noisy(body @ turn.T, rng),
    }


def test_the_turned_compass_is_named_with_its_angle_and_what_to_do() -> None:
    result = compare_compasses(three_compasses(12.0))
    assert result.outlier == "compass3"
    assert result.pair("compass1", "compass3").angle_degrees == pytest.approx(
        12.0, abs=ANGLE_TOLERANCE_DEGREES
    )
    assert result.pair("compass2", "compass1").angle_degrees < ANGLE_TOLERANCE_DEGREES
    text = result.summary()
    assert text.startswith("compass3 disagrees with the other two by 12.0°")
    assert "COMPASS_ORIENT3" in text
    assert "COMPASS_USE3 = 0" in text


def test_compasses_that_agree_name_none() -> None:
    result = compare_compasses(three_compasses(0.0))
    assert result.outlier is None
    assert not any(pair.disagrees for pair in result.pairs)
    assert result.summary().startswith("All 3 compasses agree")


def test_a_turn_below_the_limit_is_not_called_a_disagreement() -> None:
    # Significant (hundreds of standard errors) but below the 2° limit worth acting on.
    result = compare_compasses(three_compasses(ANGLE_LIMIT_DEGREES / 2))
    assert result.outlier is None


def test_a_scaled_compass_is_named_and_px4_names_get_px4_advice() -> None:
    readings = three_compasses(0.0, seed=3)
    readings = {
        "mag0": readings["compass1"],
        "mag1": readings["compass2"] * 1.0,
        "mag2": readings["compass3"] * 1.3,
    }
    result = compare_compasses(readings)
    assert result.outlier == "mag2"
    assert result.pair("mag0", "mag2").scale_ratio == pytest.approx(1 / 1.3, rel=1e-3)
    assert "CAL_MAG2_ROT" in result.summary()
    assert "CAL_MAG2_PRIO = 0" in result.summary()


def test_no_single_culprit_when_every_pair_disagrees() -> None:
    readings = three_compasses(12.0, seed=4)
    turn = Rotation.from_euler("x", 20, degrees=True).as_matrix()
    readings["compass2"] = readings["compass2"] @ turn.T
    result = compare_compasses(readings)
    assert result.outlier is None
    assert result.summary().startswith("No single compass explains")


def test_two_compasses_are_refused_with_the_other_function_named() -> None:
    readings = three_compasses(0.0)
    del readings["compass3"]
    with pytest.raises(ValueError, match=r"three or more compasses, got 2.*compare_headings"):
        compare_compasses(readings)


def test_readings_not_row_for_row_are_refused() -> None:
    readings = three_compasses(0.0)
    readings["compass3"] = readings["compass3"][:-1]
    with pytest.raises(ValueError, match="row for row; rows: compass1 3000"):
        compare_compasses(readings)


STATISTICS_RUNS = 200
SPREAD_BAND = (0.8, 1.25)
"""The empirical standard deviation of 200 runs is within about ±5 % of the truth (1σ); the
band is ±4σ or so, a false failure far below one in ten thousand."""


def test_the_angle_standard_error_matches_the_spread_of_seeded_fits() -> None:
    from magalign import fit_alignment

    rng = np.random.default_rng(7)
    truth = euler_to_matrix(0.05, -0.03, 0.02)
    rows = 300
    vectors, predicted = [], []
    for run in range(STATISTICS_RUNS):
        body, _ = body_field(rows, 1000 + run)
        fit = fit_alignment(
            noisy(body @ truth.T, rng) * 1.0, noisy(body, rng), model="affine", method="lstsq"
        )
        assert fit.covariance is not None
        phi, cov = rotation_vector_covariance(fit.matrix, fit.covariance[:9, :9])
        vectors.append(phi)
        predicted.append(np.sqrt(np.diag(cov)))
    ratio = np.std(vectors, axis=0) / np.mean(predicted, axis=0)
    assert np.all(ratio > SPREAD_BAND[0]), ratio
    assert np.all(ratio < SPREAD_BAND[1]), ratio


HEADING_TOLERANCE_DEGREES = 0.1
"""The circular mean of 3000 differences, each about 0.1° wide (50 nT on a 20,000 nT
horizontal field), is known to about 0.002°; 0.1° leaves room for the tilt's leverage."""


def level_attitudes(
    rows: int, seed: int, tilt_degrees: float = 30.0
) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    tilt = rng.uniform(-tilt_degrees, tilt_degrees, (rows, 2))
    angles = np.column_stack([tilt, rng.uniform(-180, 180, rows)])
    attitudes = Rotation.from_euler("ZYX", angles[:, ::-1], degrees=True)
    return angles, attitudes.inv().apply(FIELD_NT)


def test_the_tilt_compensated_heading_is_the_yaw_for_a_field_without_declination() -> None:
    angles, body = level_attitudes(500, 1)
    heading = np.rad2deg(tilt_compensated_heading(body, *np.deg2rad(angles[:, :2]).T))
    # FIELD_NT points 2.86° east of north: the heading is the yaw minus that declination.
    declination = math.degrees(math.atan2(FIELD_NT[1], FIELD_NT[0]))
    difference = (heading - angles[:, 2] + declination + 180) % 360 - 180
    assert np.max(np.abs(difference)) < 1e-9


def test_the_compass_off_the_attitude_is_named() -> None:
    rng = np.random.default_rng(2)
    # Level flight: a turn about the body's z is then a turn of the heading alone (tilted,
    # the same turn moves the heading less, by the tilt's cosine or so).
    angles, body = level_attitudes(ROWS, 2, tilt_degrees=0.0)
    declination = math.degrees(math.atan2(FIELD_NT[1], FIELD_NT[0]))
    turn = Rotation.from_euler("z", 8, degrees=True).as_matrix()
    readings = {"compass1": noisy(body, rng), "compass2": noisy(body @ turn.T, rng)}
    result = compare_headings(readings, angles, declination_degrees=declination)
    assert result.outlier == "compass2"
    first, second = result.compasses
    assert first.mean_difference_degrees == pytest.approx(0.0, abs=HEADING_TOLERANCE_DEGREES)
    # A compass turned +8° about z reads the field 8° to its left: heading 8° less.
    assert second.mean_difference_degrees == pytest.approx(-8.0, abs=HEADING_TOLERANCE_DEGREES)
    text = result.summary()
    assert "COMPASS_ORIENT2" in text
    assert "weaker" in text


def test_two_agreeing_compasses_name_none_and_an_independent_yaw_is_not_called_weaker() -> None:
    rng = np.random.default_rng(3)
    angles, body = level_attitudes(ROWS, 3)
    readings = {"compass1": noisy(body, rng), "compass2": noisy(body, rng)}
    result = compare_headings(readings, angles, yaw_from_compasses=False)
    assert result.outlier is None
    assert "agree on heading" in result.summary()
    assert "weaker" not in result.summary()


def test_an_attitude_of_the_wrong_shape_is_refused() -> None:
    rng = np.random.default_rng(3)
    angles, body = level_attitudes(10, 3)
    with pytest.raises(ValueError, match=r"`attitude` to have shape \(10, 3\)"):
        compare_headings({"a": noisy(body, rng), "b": body}, angles[:, :2])


def test_a_heading_that_wanders_with_the_attitude_names_its_compass():
    # Mounted 10° off about x and flown through rolls: the heading error changes sign with the
    # attitude, so its mean stays near the other's while its spread does not.
    from flight import SimulatedCompass, fly

    good = SimulatedCompass("compass1", noise=20.0)
    tilted = SimulatedCompass(
        "compass2", mounting=Rotation.from_euler("x", 10, degrees=True).as_matrix(), noise=20.0
    )
    flight = fly([good, tilted], seconds=60.0, rate_hz=10.0, rng=8)
    result = compare_headings(
        {name: flight.raw[name] for name in ("compass1", "compass2")}, flight.euler_degrees
    )
    assert result.outlier == "compass2"
    assert result.wanders
    assert "wanders" in result.summary()
    # Both straight: no outlier, and an exact spread of zero prints without a sign.
    same = compare_headings({"a": flight.body_field, "b": flight.body_field}, flight.euler_degrees)
    assert same.outlier is None
    assert not same.wanders
    assert "-0.00" not in same.summary()
