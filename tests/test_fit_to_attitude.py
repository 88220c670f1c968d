"""fit_to_attitude on a simulated IMU (magalign.imu_simulation): known rotation, delay and field.

Each estimator is judged by its normalised errors over seeds: for an honest covariance ``C`` of
``q`` parameters, ``eᵀ C⁻¹ e`` follows χ²(q), whose mean over ``M`` fits has the standard
deviation ``sqrt(2 q / M)``; the tolerance is four of those.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magalign.errors import CalibrationWarning, DegenerateDataError, MisfitWarning
from magalign.estimators import attitude_reference
from magalign.estimators.attitude_reference import fit_to_attitude
from magalign.imu_simulation import simulate_imu
from magalign.rotation import euler_to_matrix, matrix_to_euler

ROWS = 1200
SIGMAS = 4.0
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def mean_nees(errors_and_covariances, rank):
    """The mean of eᵀC⁺e over the fits, and its tolerance for a covariance of this rank."""
    values = [float(e @ np.linalg.pinv(c) @ e) for e, c in errors_and_covariances]
    mean, tolerance = float(np.mean(values)), SIGMAS * np.sqrt(2.0 * rank / len(values))
    print(f"mean NEES {mean:.3f} over {len(values)} fits, q = {rank}, tolerance ±{tolerance:.2f}")
    return mean, tolerance


def quiet(function, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        return function(*args, **kwargs)


def simulated(seed, **options):
    misalignment = np.random.default_rng(1000 + seed).uniform(-5.0, 5.0, size=3)
    return simulate_imu(ROWS, misalignment=misalignment, rng=seed, **options)


def test_given_field_rotation_errors_are_chi_square_3():
    pairs = []
    for seed in range(150):
        sim = simulated(seed)
        fit = quiet(fit_to_attitude, sim.magnetometer, sim.attitude, field=sim.truth.field)
        assert fit.parameter_names == ("alpha", "beta", "gamma")
        assert fit.field_source == "given"
        pairs.append((fit.parameters - matrix_to_euler(sim.truth.matrix), fit.covariance))
    nees, tolerance = mean_nees(pairs, 3)
    assert abs(nees - 3.0) < tolerance, nees


def test_given_field_rotation_errors_hold_with_a_noisy_attitude():
    # 0.1° of attitude noise puts 100 nT across the field the body sees, twice the
    # magnetometer's noise: the residual's covariance turns with the attitude (one 3×3
    # covariance for all rows, as fit_alignment assumes, gave a mean NEES of 4.4 here).
    pairs = []
    for seed in range(150):
        sim = simulated(seed, attitude_noise=0.002)
        fit = quiet(fit_to_attitude, sim.magnetometer, sim.attitude, field=sim.truth.field)
        pairs.append((fit.parameters - matrix_to_euler(sim.truth.matrix), fit.covariance))
    nees, tolerance = mean_nees(pairs, 3)
    assert abs(nees - 3.0) < tolerance, nees


def test_fitted_field_rotation_errors_are_chi_square_6():
    pairs = []
    for seed in range(150):
        sim = simulated(seed)
        fit = quiet(fit_to_attitude, sim.magnetometer, sim.attitude, field="fit")
        assert fit.parameter_names[3:] == ("field_east", "field_north", "field_up")
        assert fit.field_source == "fitted"
        truth = np.concatenate([matrix_to_euler(sim.truth.matrix), sim.truth.field])
        pairs.append((fit.parameters - truth, fit.covariance))
    nees, tolerance = mean_nees(pairs, 6)
    assert abs(nees - 6.0) < tolerance, nees


def test_fitted_field_and_delay_errors_are_chi_square_7():
    pairs = []
    for seed in range(80):
        # Delays of either sign up to two samples: a lagging magnetometer is negative.
        delay = float(np.random.default_rng(seed).uniform(-0.02, 0.02))
        sim = simulated(seed, delay=delay)
        fit = quiet(
            fit_to_attitude, sim.magnetometer, sim.attitude, field="fit", rate_hz=sim.rate_hz
        )
        assert fit.parameter_names[-1] == "delay"
        assert fit.alignment.delay_samples == pytest.approx(fit.delay_seconds * sim.rate_hz)
        assert fit.alignment.delay_rate_hz == sim.rate_hz
        truth = np.concatenate([matrix_to_euler(sim.truth.matrix), sim.truth.field, [delay]])
        pairs.append((fit.parameters - truth, fit.covariance))
    nees, tolerance = mean_nees(pairs, 7)
    assert abs(nees - 7.0) < tolerance, nees


def test_given_field_linear_errors_are_chi_square_9():
    pairs = []
    for seed in range(100):
        sim = simulated(seed)
        fit = quiet(
            fit_to_attitude, sim.magnetometer, sim.attitude, field=sim.truth.field, model="linear"
        )
        pairs.append((fit.parameters - sim.truth.matrix.ravel(), fit.covariance))
    nees, tolerance = mean_nees(pairs, 9)
    assert abs(nees - 9.0) < tolerance, nees


def test_a_fitted_field_with_a_linear_map_keeps_the_magnitude_given():
    sim = simulated(7)
    magnitude = float(np.linalg.norm(sim.truth.field))
    fit = quiet(
        fit_to_attitude,
        sim.magnetometer,
        sim.attitude,
        field="fit",
        field_magnitude=magnitude,
        model="linear",
    )
    assert fit.magnitude == pytest.approx(magnitude, rel=1e-12)
    # Only the direction was fitted: the field's covariance has rank 2, none along the field.
    block = fit.field_covariance
    assert np.linalg.matrix_rank(block, tol=1e-9 * np.trace(block)) == 2
    along = fit.field / magnitude
    assert along @ block @ along < 1e-9 * np.trace(block)
    error = fit.parameters[:9] - sim.truth.matrix.ravel()
    assert error @ np.linalg.solve(fit.covariance[:9, :9], error) < 30.0  # χ²(9) 99.95 %


def test_the_intrinsic_model_recovers_the_rotation_after_the_ellipsoid():
    # H = R S: a symmetric soft iron S (the intrinsic's gauge), then the rotation R.
    rotation = euler_to_matrix(3.0, -2.0, 1.5, degrees=True)
    soft = np.array([[1.1, 0.04, -0.02], [0.04, 0.95, 0.03], [-0.02, 0.03, 1.02]])
    for seed in range(3):
        sim = simulate_imu(3000, matrix=rotation @ soft, offset=(300.0, -200.0, 500.0), rng=seed)
        fit = quiet(
            fit_to_attitude,
            sim.magnetometer,
            sim.attitude,
            field=sim.truth.field,
            model="intrinsic",
        )
        assert fit.intrinsic is not None
        assert fit.alignment.model == "rotation"
        z = (fit.parameters - matrix_to_euler(rotation)) / fit.stderr
        assert np.all(np.abs(z) < 4.5), z
        # The calibrated readings are the body's field.
        body = fit.apply(sim.magnetometer)
        seen = Rotation.from_quat(sim.attitude[:, [1, 2, 3, 0]]).apply(
            sim.truth.field, inverse=True
        )
        assert np.sqrt(np.mean(np.square(body - seen))) < 2.0 * sim.truth.magnetometer_noise


def test_every_convention_and_frame_gives_the_same_answer():
    sim = simulated(3, delay=0.004)
    options = {"field": "fit", "rate_hz": sim.rate_hz}
    wxyz = quiet(fit_to_attitude, sim.magnetometer, sim.attitude, **options)
    rotations = Rotation.from_quat(sim.attitude[:, [1, 2, 3, 0]])
    yaw, pitch, roll = rotations.as_euler("ZYX", degrees=True).T
    ned = (Rotation.from_matrix(ENU_TO_NED) * rotations).as_quat()
    others = [
        quiet(fit_to_attitude, sim.magnetometer, rotations.as_quat(), convention="xyzw", **options),
        quiet(
            fit_to_attitude,
            sim.magnetometer,
            np.column_stack([roll, pitch, yaw]),
            convention="rpy-deg",
            **options,
        ),
        quiet(fit_to_attitude, sim.magnetometer, ned, convention="xyzw", frame="NED", **options),
    ]
    for other in others:
        np.testing.assert_allclose(other.parameters, wxyz.parameters, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(other.stderr, wxyz.stderr, rtol=1e-4)
    assert others[2].frame == "NED"


def test_inverted_attitudes_are_named_in_a_warning():
    sim = simulated(4)
    conjugated = sim.attitude * [1.0, -1.0, -1.0, -1.0]
    with pytest.warns(CalibrationWarning, match="look inverted"):
        fit = fit_to_attitude(sim.magnetometer, conjugated, field="fit")
    assert any("inverted" in note for note in fit.warnings)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_to_attitude(sim.magnetometer, sim.attitude, field="fit")
    assert not [w for w in caught if "inverted" in str(w.message)]
    assert fit.warnings == ()


def test_the_igrf_field_is_used_from_a_place_and_date():
    pytest.importorskip("ppigrf")
    from magalign.geomagnetic import field_vector

    place, day = (52.5, 13.4, 40.0), "2021-03-01"
    sim = simulate_imu(ROWS, field=field_vector(*place, day), rng=2)
    fit = quiet(fit_to_attitude, sim.magnetometer, sim.attitude, location=place, date=day)
    given = quiet(fit_to_attitude, sim.magnetometer, sim.attitude, field=sim.truth.field)
    assert fit.field_source == "IGRF at 52.5, 13.4, 40 m on 2021-03-01"
    np.testing.assert_allclose(fit.parameters, given.parameters, rtol=1e-9)
    # With a fitted field, the place fixes only its magnitude: a linear map is then allowed.
    linear = quiet(
        fit_to_attitude,
        sim.magnetometer,
        sim.attitude,
        field="fit",
        location=place,
        date=day,
        model="linear",
    )
    assert linear.magnitude == pytest.approx(np.linalg.norm(sim.truth.field), rel=1e-9)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({}, r"field.*location.*'fit'"),
        ({"field": "fit", "model": "linear"}, r"field_magnitude.*location"),
        ({"field": "fit", "model": "intrinsic"}, r"field_magnitude.*location"),
        ({"field": "fitted"}, "'fit' or None"),
        ({"field": (1.0, 2.0)}, r"shape \(3,\)"),
        ({"field": "fit", "convention": "zyx"}, "rpy-deg"),
        ({"field": "fit", "frame": "NWU"}, "ENU"),
        ({"field": "fit", "model": "quadratic"}, "intrinsic"),
        ({"field": (0.0, 2e4, -4e4), "field_magnitude": 5e4}, "field_magnitude"),
        ({"field": "fit", "rate_hz": 100.0, "method": "tls"}, "lstsq"),
        ({"field": "fit", "rate_hz": 100.0, "time_ordered": False}, "time order"),
        ({"field": "fit", "rate_hz": -1.0}, "rate_hz"),
        ({"location": (52.0, 13.0, 0.0)}, "date"),
    ],
)
def test_bad_options_are_refused_in_one_line(options, message):
    sim = simulate_imu(300, rng=0)
    with pytest.raises(ValueError, match=message) as raised:
        fit_to_attitude(sim.magnetometer, sim.attitude, **options)
    assert "\n" not in str(raised.value)


def test_bad_rows_are_refused_in_one_line():
    sim = simulate_imu(300, rng=0)
    attitude = sim.attitude.copy()
    attitude[17, 2] = np.nan
    with pytest.raises(ValueError, match="first row 17: drop those rows"):
        fit_to_attitude(sim.magnetometer, attitude, field="fit")
    readings = sim.magnetometer.copy()
    readings[5] = np.inf
    with pytest.raises(ValueError, match="`magnetometer` has 1 row"):
        fit_to_attitude(readings, sim.attitude, field="fit")
    with pytest.raises(ValueError, match="same number of rows"):
        fit_to_attitude(sim.magnetometer[1:], sim.attitude, field="fit")
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        fit_to_attitude(sim.attitude, sim.attitude, field="fit")


def test_turns_about_one_world_axis_cannot_fit_the_field():
    # Yaw only, at a fixed tilt: a turn of the magnetometer about the vertical looks like the
    # field's declination, and the fit refuses rather than report the start's guess.
    count = 2000
    time = np.arange(count) / 100.0
    turning = Rotation.from_euler(
        "ZYX", np.column_stack([0.8 * time, np.full(count, 0.3), np.full(count, 0.2)])
    )
    field = np.array([0.0, 25_000.0, -43_301.27])
    matrix = euler_to_matrix(2.0, -1.0, 0.5, degrees=True)
    readings = np.linalg.solve(matrix, turning.apply(field, inverse=True).T).T
    readings += np.random.default_rng(0).normal(0.0, 50.0, size=readings.shape)
    attitude = turning.as_quat()[:, [3, 0, 1, 2]]
    with pytest.raises(DegenerateDataError, match="the rotation from the field's direction"):
        fit_to_attitude(readings, attitude, field="fit")
    # With the field given, the same turns determine the rotation.
    fit = quiet(fit_to_attitude, readings, attitude, field=field)
    error = fit.parameters - matrix_to_euler(matrix)
    assert error @ np.linalg.solve(fit.covariance, error) < 21.0  # χ²(3) 99.99 %


def test_a_magnet_on_the_sensor_is_a_misfit():
    sim = simulate_imu(ROWS, offset=(8000.0, -6000.0, 3000.0), rng=4)
    with pytest.warns(MisfitWarning, match="does not fit"):
        fit = fit_to_attitude(sim.magnetometer, sim.attitude, field="fit")
    assert any("does not fit" in note for note in fit.alignment.warnings)


def _delays_with_a_noisy_attitude(count):
    """Delay errors and stated errors (s) with an attitude noisier than the magnetometer."""
    errors, stated = [], []
    for seed in range(count):
        sim = simulate_imu(
            ROWS, delay=0.003, attitude_noise=0.002, magnetometer_noise=1.0, rng=500 + seed
        )
        fit = quiet(
            fit_to_attitude, sim.magnetometer, sim.attitude, field=sim.truth.field, rate_hz=100.0
        )
        errors.append(fit.delay_seconds - 0.003)
        stated.append(fit.delay_stderr_seconds)
    return np.array(errors), np.array(stated)


def test_a_noisy_attitude_does_not_pull_the_delay(monkeypatch):
    # The attitude's noise (0.1°, 100 nT across the field) read between its samples has a
    # variance least at the half-samples, which pulls a plain least-squares delay there: at
    # 0.3 samples by several standard errors. The fit takes that pull off.
    errors, stated = _delays_with_a_noisy_attitude(30)
    spread = errors.std(ddof=1)
    assert abs(errors.mean()) < 3.0 * spread / np.sqrt(errors.size), errors.mean()
    # The stated error describes the spread (measured: within about a quarter).
    assert 0.6 < spread / np.mean(stated) < 1.6
    monkeypatch.setattr(attitude_reference, "_NOISY_REFERENCE_SHARE", np.inf)
    plain, _ = _delays_with_a_noisy_attitude(10)
    assert plain.mean() > 5.0 * spread / np.sqrt(plain.size)
