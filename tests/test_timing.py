"""Time offsets: resampling onto a common time base, and a constant delay fitted with the alignment.

A simulated pair turns at TURN_DEG_S about a precessing axis (``ma.simulate_turning``), sampled
at RATE_HZ with NOISE_NT on every component of both sensors; the sensor's sampling instants
are late by a known fraction of a sample. The delay must come back within its reported standard
error, and that standard error must match the spread over TRIALS seeded recordings. Statistical
checks state their false-failure rate: the probability that a correct implementation fails for
an unlucky choice of seeds (the seeds are fixed, so a run is reproducible).

The delay-recovery table of ``docs/accuracy.md`` ("Time offsets") is printed by

    .venv/bin/python tests/test_timing.py --trials 1000
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import pytest
from scipy import stats

import magalign as ma

RATE_HZ = 100.0
TURN_DEG_S = 30.0
N_SAMPLES = 3000
NOISE_NT = 1.0
FIELD_NT = 50_000.0
MISALIGNMENT_RAD = np.deg2rad([0.5, -0.3, 0.2])
SEED = 20_260_605
TRIALS = 200
TABLE_DELAYS = (0.0, 0.3, 1.0, 2.5)

# One recording at 1 nT: the field changes by about 260 nT per sample, the delay's standard
# error is about 1.3e-4 samples (1.3 µs at 100 Hz).
DELAY_STDERR_MAX = 1e-3
# A single seeded recording: the estimate within this many reported standard errors (the
# brief's criterion; two-sided normal false-failure rate 0.27% per recording).
WITHIN_STDERR = 3.0
# For the other delays and models checked on one recording each: 4 standard errors (6e-5).
WITHIN_STDERR_OTHERS = 4.0

# Over TRIALS recordings, sum of (error / reported stderr)² is chi-square with TRIALS degrees of
# freedom if the standard error is right; two-sided bounds at a false-failure rate of 1e-4 give
# RMS(error / stderr) in about [0.77, 1.24] for 200 trials. The whitened errors of the four
# parameters (three Euler angles and the delay), eᵀ C⁻¹ e, sum to a chi-square with 4 TRIALS
# degrees of freedom; the mean error lies within BIAS_Z standard errors of the mean. Three
# checks at 1e-4: 3e-4 for the file.
FALSE_FAILURE = 1e-4
BIAS_Z = stats.norm.isf(FALSE_FAILURE / 2)

# The not-a-knot spline reproduces cubics: only rounding is left, relative to the values.
CUBIC_RTOL = 1e-11
# Documented interpolation bound: max error <= K h⁴ max|f''''| with K = 2.5 * 5/384 including
# the not-a-knot ends (timing module notes); halving h divides the error by about 16.
SPLINE_CONSTANT = 2.5 * 5.0 / 384.0
FOURTH_ORDER_RATIO = (12.0, 20.0)

# A joint fit leaves the noise floor: 1 nT on the reference plus the resampled sensor noise
# (at most 1 nT), so below sqrt(2) nT per component, with a margin for the estimate's spread.
JOINT_RESIDUAL_MAX_NT = 1.5
# A 0.3-sample delay at 30°/s leaves tens of nT in a plain fit: more than 10× the noise floor.
PLAIN_RESIDUAL_FACTOR = 10.0


def turning(delay: float, seed: int, **options) -> ma.Simulation:
    settings = {
        "rate_hz": RATE_HZ,
        "turn_rate_deg_s": TURN_DEG_S,
        "misalignment": MISALIGNMENT_RAD,
        "noise": NOISE_NT,
        "field": FIELD_NT,
    }
    settings.update(options)
    return ma.simulate_turning(N_SAMPLES, delay_samples=delay, rng=seed, **settings)


def delay_trials(
    delay: float, trials: int, *, seed: int = SEED
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Estimates, errors of (alpha, beta, gamma, delay) and joint covariances over trials."""
    estimates, errors, covariances = [], [], []
    for trial in range(trials):
        sim = turning(delay, seed + trial)
        fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
        estimates.append(fit.delay_samples)
        errors.append(np.append(fit.alignment.euler - MISALIGNMENT_RAD, fit.delay_samples - delay))
        covariances.append(fit.covariance)
    return np.array(estimates), np.array(errors), np.array(covariances)


# --- resample -------------------------------------------------------------------------------


def test_resample_reproduces_cubic_polynomials_on_uneven_times():
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.005, 0.015, 200))
    onto = rng.uniform(times[0], times[-1], 500)

    def cubic(t):
        return np.stack([2.0 + 3.0 * t, 1.0 - t**2, 4.0 * t**3 - t], axis=1) * 1e3

    result = ma.resample(times, cubic(times), onto)
    assert np.abs(result - cubic(onto)).max() <= CUBIC_RTOL * np.abs(cubic(onto)).max()


def test_resample_error_is_fourth_order_and_within_the_documented_bound():
    frequencies = np.array([1.0, 2.0, 3.0])
    onto = np.linspace(0.0, 2.0 * np.pi, 10_007)

    def wave(t):
        return np.sin(np.add(np.outer(t, frequencies), [0.0, 0.5, 1.0]))

    errors = []
    for samples in (100, 200):
        times = np.linspace(0.0, 2.0 * np.pi, samples)
        spacing = times[1] - times[0]
        error = np.abs(ma.resample(times, wave(times), onto) - wave(onto)).max(axis=0)
        assert (error <= SPLINE_CONSTANT * spacing**4 * frequencies**4).all()
        errors.append(error)
    ratio = errors[0] / errors[1]
    assert ((ratio > FOURTH_ORDER_RATIO[0]) & (ratio < FOURTH_ORDER_RATIO[1])).all()


def test_resample_brings_a_late_sensor_onto_the_reference_instants():
    delay = 0.3
    sim = turning(delay, 0, noise=0.0, misalignment=np.zeros(3))
    times = np.arange(N_SAMPLES) / RATE_HZ
    onto = times[1:-1]  # the sensor's span is [delay, N - 1 + delay] samples
    aligned = ma.resample(times + delay / RATE_HZ, sim.sensor, onto)
    # |f''''| <= B (turn + precession)⁴ for the field components (rates in rad/s).
    rate = np.deg2rad(TURN_DEG_S + 10.0 + 10.0)
    bound = SPLINE_CONSTANT * FIELD_NT * (rate / RATE_HZ) ** 4
    assert np.abs(aligned - sim.reference[1:-1]).max() <= bound


def test_resample_outside_the_span_raises_or_gives_nan():
    times = np.arange(10.0)
    values = np.ones((10, 3))
    with pytest.raises(ValueError, match=r"`onto` has 2 time\(s\) outside the sampled span"):
        ma.resample(times, values, [-0.5, 3.0, 9.5])
    result = ma.resample(times, values, [-0.5, 0.0, 3.0, 9.0, 9.5], outside="nan")
    assert np.isnan(result[[0, 4]]).all()
    np.testing.assert_allclose(result[1:4], 1.0)


@pytest.mark.parametrize(
    ("times", "values", "onto", "options", "match"),
    [
        ([0, 1, 3, 2, 4], np.zeros((5, 3)), [1.0], {}, r"`times` to be strictly increasing; "),
        ([0, 1, 1, 2, 4], np.zeros((5, 3)), [1.0], {}, r"sample 2 \(t=1.0\) is not after"),
        ([0, 1, np.nan, 3, 4], np.zeros((5, 3)), [1.0], {}, r"`times` contains 1 non-finite"),
        ([0, 1, 2, 3, 4], np.full((5, 3), np.nan), [1.0], {}, r"`values` contains 15 non-"),
        ([0, 1, 2, 3, 4], np.zeros((5, 3)), [np.nan], {}, r"`onto` contains 1 non-finite"),
        ([0, 1, 2, 3, 4], np.zeros((5, 2)), [1.0], {}, r"`values` to have shape \(N, 3\)"),
        ([[0, 1, 2, 3, 4]], np.zeros((5, 3)), [1.0], {}, r"`times` to have shape \(N,\)"),
        ([0, 1, 2, 3, 4], np.zeros((5, 3)), [[1.0]], {}, r"`onto` to have shape \(N,\)"),
        ([0, 1, 2, 3], np.zeros((5, 3)), [1.0], {}, r"`times` and `values` must have the same"),
        ([0, 1, 2], np.zeros((3, 3)), [1.0], {}, r"at least 4 samples for a cubic spline, got 3"),
        ([0, 1, 2, 3, 4], np.zeros((5, 3)), [1.0], {"outside": "clip"}, r"Unknown `outside`"),
        (["a", "b", "c", "d"], np.zeros((4, 3)), [1.0], {}, r"`times` to be numeric"),
    ],
)
def test_resample_refuses_bad_input(times, values, onto, options, match):
    with pytest.raises(ValueError, match=match):
        ma.resample(times, values, onto, **options)


# --- simulate_turning -----------------------------------------------------------------------


def test_simulated_delay_shifts_the_sensor_instants():
    late = ma.simulate_turning(500, delay_samples=3.0)
    on_time = ma.simulate_turning(503)
    np.testing.assert_allclose(late.sensor, on_time.sensor[3:], atol=1e-9)
    np.testing.assert_allclose(late.reference, on_time.reference[:500], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(late.sensor, axis=1), 50_000.0)


def test_simulated_pair_turns_at_the_given_rate():
    sim = ma.simulate_turning(1000, rate_hz=RATE_HZ, turn_rate_deg_s=TURN_DEG_S)
    unit = sim.sensor / np.linalg.norm(sim.sensor, axis=1, keepdims=True)
    angle = np.arccos(np.clip(np.sum(unit[1:] * unit[:-1], axis=1), -1.0, 1.0))
    # The field turns at most as fast as the sensor does (about the component across it).
    assert np.rad2deg(angle.max()) * RATE_HZ <= TURN_DEG_S + 10.0 + 1e-6
    assert np.rad2deg(angle.mean()) * RATE_HZ > 0.5 * TURN_DEG_S


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"rate_hz": 0.0}, r"`rate_hz` to be a sampling rate > 0 in Hz, got 0.0"),
        ({"turn_rate_deg_s": -1.0}, r"`turn_rate_deg_s` to be a turning rate > 0"),
        ({"precession_deg_s": -1.0}, r"`precession_deg_s` to be a precession rate >= 0"),
        ({"delay_samples": np.nan}, r"`delay_samples` to be finite"),
        ({"noise": -1.0}, r"`noise` to be a standard deviation >= 0"),
        ({"misalignment": [1.0, 2.0]}, r"`misalignment` to be a \(3, 3\) matrix or three"),
    ],
)
def test_simulate_turning_refuses_bad_input(options, match):
    with pytest.raises(ValueError, match=match):
        ma.simulate_turning(100, **options)


# --- fit_delay --------------------------------------------------------------------------------


def test_a_delay_of_0_3_samples_is_recovered_within_three_standard_errors():
    sim = turning(0.3, SEED)
    fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
    assert fit.converged
    assert 0.0 < fit.stderr_samples < DELAY_STDERR_MAX
    assert abs(fit.delay_samples - 0.3) < WITHIN_STDERR * fit.stderr_samples
    assert fit.delay_seconds == pytest.approx(fit.delay_samples / RATE_HZ)
    assert fit.stderr_seconds == pytest.approx(fit.stderr_samples / RATE_HZ)
    assert fit.parameter_names == ("alpha", "beta", "gamma", "delay")
    assert fit.covariance.shape == (4, 4)
    assert fit.covariance[-1, -1] == pytest.approx(fit.stderr_samples**2)
    # 1 nT against 260 nT per sample, with the spline derivative's noise gain of 2.8.
    assert 0.0 < fit.noise_share < 1e-3
    # White noise: no row repeats or interpolates its neighbours, the native rate is the rate.
    assert fit.repeated_fraction == 0.0
    assert fit.interpolated_fraction == 0.0
    assert fit.native_rate_hz == RATE_HZ
    assert not fit.upsampled
    assert fit.segments == 14  # 2988 rows in segments of at least 200
    assert fit.stderr_kind in ("sandwich", "jackknife over 14 segments")


def test_zero_delay_gives_zero():
    sim = turning(0.0, SEED + 1)
    fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
    assert fit.converged
    assert abs(fit.delay_samples) < WITHIN_STDERR * fit.stderr_samples
    assert fit.stderr_samples < DELAY_STDERR_MAX


def test_exact_data_give_the_delay_to_rounding():
    sim = turning(0.37, 0, noise=0.0)
    fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
    assert fit.converged
    assert abs(fit.delay_samples - 0.37) < 1e-8


@pytest.mark.parametrize("delay", [-1.7, 2.5, 4.6])
def test_whole_and_negative_delays_are_recovered(delay):
    sim = turning(delay, SEED + 2)
    fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
    assert fit.converged
    assert abs(fit.delay_samples - delay) < WITHIN_STDERR_OTHERS * fit.stderr_samples


@pytest.mark.parametrize("model", ["linear", "affine"])
def test_other_models_recover_the_delay(model):
    sim = turning(0.3, SEED + 3)
    fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model=model)
    assert fit.converged
    assert fit.alignment.model == model
    assert fit.covariance.shape == (len(ma.PARAMETER_NAMES[model]) + 1,) * 2
    assert abs(fit.delay_samples - 0.3) < WITHIN_STDERR_OTHERS * fit.stderr_samples


def test_a_delay_looks_like_misalignment_and_the_joint_fit_removes_it():
    sim = turning(0.3, SEED + 4)
    plain = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    joint = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")

    assert (joint.alignment.residual_rms < JOINT_RESIDUAL_MAX_NT).all()
    assert (plain.residual_rms > PLAIN_RESIDUAL_FACTOR * joint.alignment.residual_rms).all()

    # Whitened Euler-angle errors: chi-square with 3 degrees of freedom, bound at 1e-4.
    bound = stats.chi2.isf(FALSE_FAILURE, 3)
    plain_error = plain.euler - MISALIGNMENT_RAD
    joint_error = joint.alignment.euler - MISALIGNMENT_RAD
    # The plain fit is off by far more than the joint fit's uncertainty (its own covariance may
    # widen to take the delay's correlated residual for noise).
    joint_angles = joint.covariance[:3, :3]
    assert plain_error @ np.linalg.solve(joint_angles, plain_error) > 100.0 * bound
    assert joint_error @ np.linalg.solve(joint.covariance[:3, :3], joint_error) < bound

    # Resampling the sensor at the fitted delay and applying the alignment reaches the floor.
    times = np.arange(N_SAMPLES) / RATE_HZ
    inside = slice(1, -1)
    aligned = ma.resample(times + joint.delay_seconds, sim.sensor, times[inside])
    residual = sim.reference[inside] - joint.alignment.apply(aligned)
    assert (np.sqrt(np.mean(residual**2, axis=0)) < JOINT_RESIDUAL_MAX_NT).all()


@pytest.fixture(scope="module")
def trials_at_0_3():
    return delay_trials(0.3, TRIALS)


def test_reported_stderr_matches_monte_carlo_spread(trials_at_0_3):
    _, errors, covariances = trials_at_0_3
    stderr = np.sqrt(covariances[:, -1, -1])
    normalised = np.sum((errors[:, -1] / stderr) ** 2)
    low, high = stats.chi2.ppf([FALSE_FAILURE / 2, 1 - FALSE_FAILURE / 2], TRIALS)
    assert low < normalised < high, np.sqrt(normalised / TRIALS)
    spread = errors[:, -1].std(ddof=1)
    assert abs(errors[:, -1].mean()) < BIAS_Z * spread / np.sqrt(TRIALS)


def test_joint_covariance_matches_monte_carlo(trials_at_0_3):
    _, errors, covariances = trials_at_0_3
    whitened = sum(e @ np.linalg.solve(c, e) for e, c in zip(errors, covariances, strict=True))
    low, high = stats.chi2.ppf([FALSE_FAILURE / 2, 1 - FALSE_FAILURE / 2], 4 * TRIALS)
    assert low < whitened < high, whitened / (4 * TRIALS)


def test_a_noisy_recording_is_not_pulled_towards_the_half_samples():
    # At 30 nT the resampled noise's variance, least at half a sample, would pull a plain
    # least-squares delay by about 6 standard errors at 0.3 samples (measured); fit_delay takes
    # that pull off. The mean of the normalised errors over the trials is N(0, 1/trials).
    trials = 10
    normalised = []
    for trial in range(trials):
        sim = turning(0.3, SEED + trial, noise=30.0)
        fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
        normalised.append((fit.delay_samples - 0.3) / fit.stderr_samples)
    assert abs(np.mean(normalised)) < BIAS_Z / np.sqrt(trials)


# Residuals correlated in time: an AR(1) error on the reference, ρ = AR_RHO per sample (a
# correlation time of about 20 samples), AR_SIGMA_NT marginal. Its long-run variance is
# (1 + ρ)/(1 - ρ) = 39 times its variance, while the sandwich's four lags hold
# 1 + 2(ρ + ρ² + ρ³ + ρ⁴) = 8.05 of it: the sandwich's variance is about 4.8 times too small.
# The jackknife over K = 16 segments of 375 rows makes (error / stderr) about Student's t with
# K - 1 = 15 degrees of freedom, E z² = 15/13, var z² = 3·15²/(13·11) - (15/13)² = 3.39; the
# segments' correlation at their ends biases the variance low by about 2ρ/((1 - ρ) 375) = 10%.
AR_RHO = 0.95
AR_SIGMA_NT = 30.0
AR_SAMPLES = 6000
AR_TRIALS = 40
T15_MEAN_SQUARE = 15.0 / 13.0
T15_VARIANCE_OF_SQUARE = 3.0 * 15.0**2 / (13.0 * 11.0) - T15_MEAN_SQUARE**2
AR_SEGMENT_BIAS = 1.10
# Mean z² over AR_TRIALS within 4 standard deviations of its mean (about 6e-5 each side for a
# normal mean; the t's heavy tail makes the upper side a few times likelier).
AR_MEAN_SQUARE_BOUNDS = (
    T15_MEAN_SQUARE - 4.0 * np.sqrt(T15_VARIANCE_OF_SQUARE / AR_TRIALS),
    AR_SEGMENT_BIAS * T15_MEAN_SQUARE + 4.0 * np.sqrt(T15_VARIANCE_OF_SQUARE / AR_TRIALS),
)


def ar1(rows: int, seed: int) -> np.ndarray:
    """An AR(1) process ``(rows, 3)``, coefficient AR_RHO, marginal deviation AR_SIGMA_NT."""
    rng = np.random.default_rng(seed)
    innovation = np.sqrt(1.0 - AR_RHO**2) * AR_SIGMA_NT
    values = np.empty((rows, 3))
    values[0] = rng.normal(0.0, AR_SIGMA_NT, 3)
    steps = rng.normal(0.0, innovation, (rows, 3))
    for row in range(1, rows):
        values[row] = AR_RHO * values[row - 1] + steps[row]
    return values


def test_time_correlated_residuals_get_a_calibrated_jackknife_error():
    z, z_sandwich = [], []
    for trial in range(AR_TRIALS):
        sim = ma.simulate_turning(
            AR_SAMPLES,
            delay_samples=0.3,
            rng=SEED + trial,
            rate_hz=RATE_HZ,
            turn_rate_deg_s=TURN_DEG_S,
            misalignment=MISALIGNMENT_RAD,
            noise=NOISE_NT,
            field=FIELD_NT,
        )
        reference = sim.reference + ar1(AR_SAMPLES, SEED + 500_000 + trial)
        fit = ma.fit_delay(reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
        assert fit.segments == 16
        z.append((fit.delay_samples - 0.3) / fit.stderr_samples)
        z_sandwich.append((fit.delay_samples - 0.3) / fit.sandwich_stderr_samples)
    low, high = AR_MEAN_SQUARE_BOUNDS
    # The sandwich alone is too small: its z² average is far above what honest errors give.
    assert np.mean(np.square(z_sandwich)) > high
    assert low < np.mean(np.square(z)) < high, np.mean(np.square(z))


# An upsampled stream: a sensor sampling at 100 Hz, its samples doubled with midpoints (200 Hz)
# and read by sample-and-hold at 2000/7 = 285.714 Hz, as in the BROAD recordings. Per ten rows,
# seven half-samples: three repeats, 3.5 midpoints, 3.5 new samples.
UPSAMPLED_FINE_HZ = 2000.0
UPSAMPLED_ROWS = 8000


def upsampled_stream(seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Reference rows, the upsampled sensor stream, the mean lag of the hold in samples."""
    fine = ma.simulate_turning(
        7 * UPSAMPLED_ROWS + 40, rate_hz=UPSAMPLED_FINE_HZ, turn_rate_deg_s=90.0, rng=seed
    )
    rng = np.random.default_rng(seed)
    native = fine.sensor[::20] + rng.normal(0.0, 20.0, (len(fine.sensor[::20]), 3))
    half = np.empty((2 * len(native) - 1, 3))
    half[0::2], half[1::2] = native, 0.5 * (native[:-1] + native[1:])
    rows = np.arange(UPSAMPLED_ROWS) * 7  # indices on the 2000 Hz grid
    sensor = half[rows // 10]
    reference = fine.reference[rows] + rng.normal(0.0, 5.0, (UPSAMPLED_ROWS, 3))
    # A row shows the half-sample taken (7 i mod 10) / 2000 s before it: 4.5 / 2000 s on average.
    return reference, sensor, -4.5 / 7.0


def test_an_upsampled_stream_is_detected_and_its_delay_found():
    reference, sensor, lag = upsampled_stream(3)
    rate = UPSAMPLED_FINE_HZ / 7.0
    with pytest.warns(ma.CalibrationWarning, match=r"stream is upsampled: 30% of its rows"):
        fit = ma.fit_delay(reference, sensor, rate_hz=rate, model="rotation")
    assert fit.converged
    assert fit.upsampled
    assert fit.repeated_fraction == pytest.approx(0.3, abs=1e-3)
    assert fit.interpolated_fraction == pytest.approx(0.35, abs=1e-3)
    assert fit.native_rate_hz == pytest.approx(100.0, rel=1e-2)
    assert fit.stderr_kind == "jackknife over 16 segments"
    # The hold's lag varies from row to row; its mean is the delay the fit finds.
    assert abs(fit.delay_samples - lag) < 4.0 * fit.stderr_samples
    assert fit.stderr_samples < 0.01


def test_a_fixed_turning_axis_is_refused():
    sim = turning(0.3, 0, precession_deg_s=0.0)
    with pytest.raises(ma.DegenerateDataError, match=r"turned about one fixed axis at a steady"):
        ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")


def test_a_still_array_is_refused():
    rng = np.random.default_rng(0)
    still = np.array([20_000.0, 5_000.0, 45_000.0]) + rng.normal(0.0, 1.0, (500, 3))
    with pytest.raises(ma.DegenerateDataError, match=r"does not excite the rotation model"):
        ma.fit_delay(still, still + rng.normal(0.0, 1.0, (500, 3)), model="rotation")


@pytest.mark.parametrize("turn_rate_deg_s", [0.5, 2.0])
def test_turning_too_slowly_for_the_noise_is_refused(turn_rate_deg_s):
    # At 0.5°/s the field changes by 4 nT per sample, under the 30 nT noise.
    sim = turning(0.3, 0, turn_rate_deg_s=turn_rate_deg_s, noise=30.0)
    with pytest.raises(ma.DegenerateDataError, match=r"the sensor noise makes up \d+% of the"):
        ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")


def test_a_delay_beyond_the_search_range_warns():
    sim = turning(7.2, 0)
    with pytest.warns(ma.CalibrationWarning, match=r"end of the search range"):
        fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
    assert not fit.converged
    assert fit.delay_samples == 5.0
    wider = ma.fit_delay(
        sim.reference, sim.sensor, rate_hz=RATE_HZ, max_delay_samples=10.0, model="rotation"
    )
    assert wider.converged
    assert abs(wider.delay_samples - 7.2) < WITHIN_STDERR_OTHERS * wider.stderr_samples


def test_noise_too_large_for_the_turning_rate_warns():
    sim = turning(0.3, 0, noise=100.0)
    with pytest.warns(ma.CalibrationWarning, match=r"standard error is understated"):
        fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
    assert fit.noise_share > 0.2


def test_no_warning_on_a_good_recording():
    sim = turning(0.3, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"rate_hz": 0.0}, r"`rate_hz` to be a sampling rate > 0 in Hz, got 0.0"),
        ({"rate_hz": np.nan}, r"`rate_hz` to be a sampling rate > 0 in Hz, got nan"),
        ({"rate_hz": "fast"}, r"`rate_hz` to be a sampling rate > 0 in Hz, got 'fast'"),
        ({"max_delay_samples": -1.0}, r"`max_delay_samples` to be a number of samples > 0"),
        ({"model": "quadratic"}, r"Unknown `model` 'quadratic'; expected one of"),
        ({"max_delay_samples": 60.0}, r"needs at least 50 rows besides the 61 left out at each"),
    ],
)
def test_fit_delay_refuses_bad_options(options, match):
    sim = turning(0.3, 0, noise=0.0)
    with pytest.raises(ValueError, match=match):
        ma.fit_delay(sim.reference[:150], sim.sensor[:150], **options)


@pytest.mark.parametrize(
    ("reference", "sensor", "match"),
    [
        (np.zeros((100, 3)), np.zeros((99, 3)), r"`reference` and `sensor` must have the same"),
        (np.zeros((100, 2)), np.zeros((100, 3)), r"`reference` to have shape \(N, 3\)"),
        (np.zeros((100, 3)), np.full((100, 3), np.nan), r"`sensor` contains 300 non-finite"),
        (np.zeros((40, 3)), np.zeros((40, 3)), r"i.e. 62 samples; got 40"),
    ],
)
def test_fit_delay_refuses_bad_readings(reference, sensor, match):
    with pytest.raises(ValueError, match=match):
        ma.fit_delay(reference, sensor, model="rotation")


# --- the table of docs/accuracy.md ------------------------------------------------------------


def recovery_table(trials: int) -> str:
    """Markdown table: true delay, mean estimate, mean reported stderr, Monte Carlo spread."""
    lines = [
        "| true delay (samples) | mean estimate | reported stderr (RMS) | Monte Carlo spread | "
        "spread ÷ stderr | bias ÷ (spread/√trials) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for row, delay in enumerate(TABLE_DELAYS, start=1):
        # Independent noise for each row: the seeds of one row are not reused by another.
        estimates, _, covariances = delay_trials(delay, trials, seed=SEED + row * 1_000_000)
        stderr = np.sqrt(np.mean(covariances[:, -1, -1]))
        spread = estimates.std(ddof=1)
        bias_z = (estimates.mean() - delay) / (spread / np.sqrt(trials))
        lines.append(
            f"| {delay:.1f} | {estimates.mean():.6f} | {stderr:.3g} | {spread:.3g} | "
            f"{spread / stderr:.3f} | {bias_z:+.2f} |"
        )
    return "\n".join(lines)


NOISE_SWEEP_NT = (1.0, 10.0, 30.0, 50.0, 100.0)


def noise_table(trials: int) -> str:
    """Markdown table: the standard error against the spread as the noise grows (0.3 samples)."""
    lines = [
        "| noise (nT) | `noise_share` (median) | reported stderr (RMS) | "
        "Monte Carlo spread | spread ÷ stderr | bias ÷ (spread/√trials) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for row, noise in enumerate(NOISE_SWEEP_NT, start=1):
        errors, variances, shares = [], [], []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ma.CalibrationWarning)
            for trial in range(trials):
                sim = turning(0.3, SEED + 10_000_000 * row + trial, noise=noise)
                fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation")
                errors.append(fit.delay_samples - 0.3)
                variances.append(fit.stderr_samples**2)
                shares.append(fit.noise_share)
        share = np.median(shares)
        errors = np.array(errors)
        stderr, spread = np.sqrt(np.mean(variances)), errors.std(ddof=1)
        bias_z = errors.mean() / (spread / np.sqrt(trials))
        lines.append(
            f"| {noise:g} | {share:.2g}{' (warns)' if share > 0.2 else ''} | {stderr:.3g} | "
            f"{spread:.3g} | {spread / stderr:.3f} | {bias_z:+.2f} |"
        )
    return "\n".join(lines)


def plain_fit_table() -> str:
    """Markdown table: what a delay does to a plain rotation fit, and the joint fit (one seed)."""
    lines = [
        "| true delay (samples) | plain fit: residual RMS (nT) | plain fit: angle error (°) | "
        "joint fit: residual RMS (nT) | joint fit: angle error (°) |",
        "|---:|---:|---:|---:|---:|",
    ]
    for delay in TABLE_DELAYS:
        sim = turning(delay, SEED)
        plain = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
        joint = ma.fit_delay(sim.reference, sim.sensor, rate_hz=RATE_HZ, model="rotation").alignment
        cells = []
        for fit in (plain, joint):
            turn = ma.euler_to_matrix(*MISALIGNMENT_RAD).T @ fit.matrix
            angle = np.rad2deg(np.arccos(np.clip((np.trace(turn) - 1.0) / 2.0, -1.0, 1.0)))
            cells += [f"{np.sqrt(np.mean(fit.residual_rms**2)):.2f}", f"{angle:.2g}"]
        lines.append(f"| {delay:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    arguments = parser.parse_args()
    print(
        f"{arguments.trials} trials per delay, {N_SAMPLES} samples at {RATE_HZ:g} Hz, "
        f"{TURN_DEG_S:g}°/s, {NOISE_NT:g} nT noise, {FIELD_NT:g} nT field, model='rotation'"
    )
    print(recovery_table(arguments.trials))
    print()
    print(plain_fit_table())
    print()
    print(f"{arguments.trials // 3} trials per noise level, delay 0.3 samples")
    print(noise_table(arguments.trials // 3))
