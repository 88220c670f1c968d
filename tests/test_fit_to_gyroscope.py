"""The magnetometer-to-gyroscope rotation, delay and gyro bias from rates alone (simulated).

``fit_to_gyroscope`` fits ``H ṁ(t) + (ω_g(t + τ) - b) × H (m(t) - o) = 0`` (filtered), with no
attitude and no field. On ``simulate_imu`` (a tumbling IMU with exact rates, white noise) the
rotation, offset, bias and delay must be recovered within the errors the fit states: the mean
normalised error ``eᵀ C⁻¹ e`` over many seeds is that of Hotelling's T² for a covariance with
the jackknife's ``B - 1`` degrees of freedom, ``q (B - 1) / (B - q - 2)``, within three of its
standard errors over the seeds (from the F distribution's spread).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import CalibrationWarning, DegenerateDataError
from magalign.estimators.gyroscope_reference import OFFSET_NAMES, fit_to_gyroscope
from magalign.imu_simulation import simulate_imu
from magalign.rotation import euler_to_matrix, matrix_to_euler

RATE_HZ = 100.0
ROWS = 4000
SEEDS = 100
# A large rotation (90° about z, then 30° about x), a lagging magnetometer, a gyro bias and a
# hard-iron offset.
MISALIGNMENT_DEG = (90.0, 0.0, 30.0)
DELAY_S = -0.012
BIAS = (0.01, -0.02, 0.005)
OFFSET = (300.0, -200.0, 100.0)
MAX_DELAY_SAMPLES = 3.0


def simulated(seed: int, **options):
    rows = options.pop("rows", ROWS)
    settings = {
        "rate_hz": RATE_HZ,
        "misalignment": MISALIGNMENT_DEG,
        "delay": DELAY_S,
        "gyro_bias": BIAS,
        "offset": OFFSET,
        "rng": seed,
    }
    settings.update(options)
    return simulate_imu(rows, **settings)


def truth_of(sim) -> np.ndarray:
    """The parameters in the fit's order: angles, offset (m_true = m - o), bias, delay."""
    h = sim.truth.matrix
    offset = -np.linalg.solve(h, sim.truth.offset)  # body = H m + o_sim = H (m - o)
    return np.concatenate([matrix_to_euler(h), offset, sim.truth.gyro_bias, [sim.truth.delay]])


def quiet_fit(sim, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fit_to_gyroscope(
            sim.magnetometer,
            sim.gyroscope,
            rate_hz=sim.rate_hz,
            max_delay_samples=MAX_DELAY_SAMPLES,
            **options,
        )


def hotelling_mean_and_spread(q: int, nu: int) -> tuple[float, float]:
    """Mean and standard deviation of ``T² = q ν / (ν - q + 1) F(q, ν - q + 1)``."""
    d1, d2 = q, nu - q + 1
    scale = q * nu / d2
    mean = d2 / (d2 - 2)
    variance = 2 * d2**2 * (d1 + d2 - 2) / (d1 * (d2 - 2) ** 2 * (d2 - 4))
    return scale * mean, scale * np.sqrt(variance)


@pytest.fixture(scope="module")
def many_fits():
    sims = [simulated(seed) for seed in range(SEEDS)]
    return [quiet_fit(sim) for sim in sims], np.array([truth_of(sim) for sim in sims])


def test_rotation_offset_bias_and_delay_are_recovered_within_their_stated_errors(many_fits):
    fits, truths = many_fits
    errors = np.array([fit.parameters for fit in fits]) - truths
    scores = [e @ np.linalg.solve(fit.covariance, e) for e, fit in zip(errors, fits, strict=True)]
    q = truths.shape[1]
    batches = int(fits[0].covariance_kind.split()[2])
    mean, spread = hotelling_mean_and_spread(q, batches - 1)
    tolerance = 3.0 * spread / np.sqrt(SEEDS)
    assert abs(np.mean(scores) - mean) < tolerance, (np.mean(scores), mean, tolerance)
    # Each parameter alone: a Student t with B - 1 degrees of freedom, E z² = ν / (ν - 2).
    z2 = np.mean(np.square(errors / np.array([fit.stderr for fit in fits])), axis=0)
    nu = batches - 1
    t_mean = nu / (nu - 2)
    t_spread = np.sqrt(2 * nu**2 * (nu - 1) / ((nu - 2) ** 2 * (nu - 4)))
    assert np.all(np.abs(z2 - t_mean) < 4.0 * t_spread / np.sqrt(SEEDS)), np.round(z2, 2)


def test_the_estimates_are_unbiased(many_fits):
    fits, truths = many_fits
    errors = np.array([fit.parameters for fit in fits]) - truths
    stderr = np.array([fit.stderr for fit in fits])
    # The mean error over the seeds against its own standard error (the spread over seeds).
    t = errors.mean(axis=0) / (errors.std(axis=0, ddof=1) / np.sqrt(SEEDS))
    assert np.all(np.abs(t) < 4.0), np.round(t, 2)
    # And small against one fit's error.
    assert np.all(np.abs(errors.mean(axis=0)) < 0.5 * stderr.mean(axis=0))


def test_the_result_says_what_was_fitted(many_fits):
    fit = many_fits[0][0]
    assert fit.reference == "gyroscope"
    assert fit.parameter_names == (
        ("alpha", "beta", "gamma", *OFFSET_NAMES, "bias_x", "bias_y", "bias_z", "delay")
    )
    assert fit.alignment.model == "rotation"
    np.testing.assert_array_equal(fit.alignment.offset, np.zeros(3))
    assert fit.covariance_kind.startswith("jackknife over")
    assert fit.residual_unit == "nT/s"
    assert fit.delay_seconds == pytest.approx(DELAY_S, abs=5 * fit.delay_stderr_seconds)
    np.testing.assert_allclose(
        fit.gyro_bias, BIAS, atol=5 * np.sqrt(np.diag(fit.gyro_bias_covariance)).max()
    )
    # alignment.apply carries the magnetometer into the gyroscope's (body) frame.
    sim = simulated(0)
    carried = fit.alignment.apply(sim.magnetometer - fit.parameters[3:6])
    expected = sim.magnetometer @ sim.truth.matrix.T + sim.truth.offset
    assert np.sqrt(np.mean(np.square(carried - expected))) < 100.0


def test_no_bias_is_fitted_when_told_not_to():
    sim = simulated(1, gyro_bias=(0.0, 0.0, 0.0))
    fit = quiet_fit(sim, fit_bias=False)
    assert fit.gyro_bias is None
    assert fit.gyro_bias_covariance is None
    assert not any(name.startswith("bias") for name in fit.parameter_names)
    turn = Rotation.from_matrix(fit.alignment.matrix @ sim.truth.matrix.T).magnitude()
    assert turn < 5 * np.max(fit.stderr[:3])


def test_a_fixed_delay_and_no_offset():
    sim = simulated(2, delay=0.0, offset=(0.0, 0.0, 0.0))
    fit = quiet_fit(sim, fit_delay=False, fit_offset=False)
    assert fit.parameter_names == ("alpha", "beta", "gamma", "bias_x", "bias_y", "bias_z")
    assert fit.delay_seconds is None
    assert fit.delay_stderr_seconds is None
    error = fit.parameters - np.concatenate([matrix_to_euler(sim.truth.matrix), BIAS])
    assert error @ np.linalg.solve(fit.covariance, error) < 40.0  # χ²(6) far tail ~ 22


def test_degrees_per_second_give_the_same_fit():
    sim = simulated(3)
    in_radians = quiet_fit(sim)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        in_degrees = fit_to_gyroscope(
            sim.magnetometer,
            np.degrees(sim.gyroscope),
            rate_hz=RATE_HZ,
            gyro_unit="deg/s",
            max_delay_samples=MAX_DELAY_SAMPLES,
        )
    np.testing.assert_allclose(in_degrees.parameters, in_radians.parameters, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(in_degrees.covariance, in_radians.covariance, rtol=1e-6, atol=1e-20)


def turning_about_z(rows: int, rng: int) -> tuple[np.ndarray, np.ndarray]:
    """A sensor turned about its z axis only, at a varying rate, in a dipping field."""
    generator = np.random.default_rng(rng)
    t = np.arange(rows) / RATE_HZ
    angle = 3.0 * np.sin(0.3 * t) + 0.5 * t
    rate = 0.9 * np.cos(0.3 * t) + 0.5
    world = np.array([0.0, 25_000.0, -43_301.27])
    body = Rotation.from_euler("z", angle[:, None]).apply(world, inverse=True)
    gyroscope = np.stack([0 * t, 0 * t, rate], axis=1) + generator.normal(0, 0.005, (rows, 3))
    return body + generator.normal(0.0, 50.0, (rows, 3)), gyroscope


def test_turning_about_one_axis_is_refused():
    magnetometer, gyroscope = turning_about_z(ROWS, 4)
    with pytest.raises(DegenerateDataError, match="more than one axis") as caught:
        fit_to_gyroscope(magnetometer, gyroscope, rate_hz=RATE_HZ)
    assert "\n" not in str(caught.value)


def test_no_motion_is_refused():
    generator = np.random.default_rng(5)
    magnetometer = np.array([1e4, 2e4, -4e4]) + generator.normal(0, 50.0, (ROWS, 3))
    gyroscope = np.array([0.01, 0.0, -0.02]) + generator.normal(0, 0.005, (ROWS, 3))
    with pytest.raises(DegenerateDataError, match="no turning") as caught:
        fit_to_gyroscope(magnetometer, gyroscope, rate_hz=RATE_HZ)
    assert "more than one axis" in str(caught.value)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("shape", "shape"),
        ("rows", "same number of rows"),
        ("nan", "non-finite"),
        ("unit", "gyro_unit"),
        ("rate", "rate_hz"),
        ("short", "rows"),
        ("cutoff", "cutoff_hz"),
    ],
)
def test_bad_inputs_are_refused_in_one_line(change, message):
    sim = simulated(6, rows=ROWS)
    magnetometer, gyroscope = sim.magnetometer.copy(), sim.gyroscope.copy()
    options = {"rate_hz": RATE_HZ}
    if change == "shape":
        magnetometer = magnetometer[:, :2]
    elif change == "rows":
        gyroscope = gyroscope[:-1]
    elif change == "nan":
        gyroscope[100, 1] = np.nan
    elif change == "unit":
        options["gyro_unit"] = "rpm"
    elif change == "rate":
        options["rate_hz"] = -1.0
    elif change == "short":
        magnetometer, gyroscope = magnetometer[:500], gyroscope[:500]
    elif change == "cutoff":
        options["cutoff_hz"] = 0.3 * RATE_HZ
    with pytest.raises(ValueError, match=message) as caught:
        fit_to_gyroscope(magnetometer, gyroscope, **options)
    assert "\n" not in str(caught.value)


def test_an_upsampled_magnetometer_is_named_with_the_fix():
    sim = simulated(7)
    held = sim.magnetometer.copy()
    held[1::2] = held[0:-1:2]  # every other row repeats the one before: a 50 Hz magnetometer
    with pytest.warns(CalibrationWarning, match="upsampled.*cutoff_hz"):
        fit_to_gyroscope(
            held, sim.gyroscope, rate_hz=RATE_HZ, cutoff_hz=5.0, max_delay_samples=MAX_DELAY_SAMPLES
        )


def test_an_intrinsic_calibration_is_applied_first():
    rotation = euler_to_matrix(*MISALIGNMENT_DEG, degrees=True)
    soft = np.array([[1.05, 0.02, -0.01], [0.02, 0.97, 0.03], [-0.01, 0.03, 1.02]])
    sim = simulated(8, matrix=rotation @ soft)
    hard = -np.linalg.solve(rotation @ soft, sim.truth.offset)  # the raw reading of no field
    intrinsic = Intrinsic(
        matrix=soft,
        offset=hard,
        model="ellipsoid",
        field=None,
        n_samples=ROWS,
        residual_rms=0.0,
        covariance=None,
        degrees_of_freedom=ROWS - 9,
        condition_number=1.0,
        magnitude_spread=0.0,
        coverage=1.0,
        converged=True,
        iterations=0,
    )
    fit = quiet_fit(sim, intrinsic=intrinsic)
    assert fit.intrinsic is intrinsic
    turn = Rotation.from_matrix(fit.alignment.matrix @ rotation.T).magnitude()
    assert turn < 5 * np.max(fit.stderr[:3])
    offset = fit.parameters[3:6]  # what remains after the intrinsic: nothing
    assert np.all(np.abs(offset) < 5 * fit.stderr[3:6]), (offset, fit.stderr[3:6])
    body = sim.magnetometer @ (rotation @ soft).T + sim.truth.offset
    assert np.sqrt(np.mean(np.square(fit.apply(sim.magnetometer) - body))) < 200.0
