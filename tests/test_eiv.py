"""Errors in variables (``method="tls"``): exact data, no bias at low SNR, digits, the noise ratio.

The bias checks use the mean error over TRIALS seeded fits of N_BIAS samples at a noise of 1%
of the field (MEMS sensors), in units of its standard error (the fits' own covariance divided
by TRIALS). Under no bias each of these z-values is standard normal; BIAS_Z is the two-sided
quantile at a false-failure rate of 1e-6 per parameter. Least squares is biased there by
``-3 σ² / F²`` times each entry (regression dilution, :mod:`magalign.eiv`): the test checks
that this predicted bias is what it shows, and that it is far beyond BIAS_Z.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import magalign as ma
from magalign.estimators.alignment import alignment_moments, solve_alignment
from magalign.reductions.engine import reduce

FIELD_NT = 50_000.0
MEMS_NOISE_NT = 500.0  # 1% of the field
TRIALS = 20
N_BIAS = 50_000
SEED = 20_250_503
PER_PARAMETER_FALSE_FAILURE = 1e-6
BIAS_Z = stats.norm.isf(PER_PARAMETER_FALSE_FAILURE / 2)  # 4.89
MATRIX = 1.02 * ma.euler_to_matrix(0.2, -0.3, 0.1)
OFFSET_NT = np.array([300.0, -150.0, 60.0])
# Exact data are fitted to the rounding of sums of N products of 50,000 nT readings.
EXACT_ATOL = 1e-12
# tls and lstsq differ by the regression dilution 3 σ² / F² (4e-12 at 1e6) and by rounding.
HIGH_SNR_STDERR_FRACTION = 1e-3
# The stationarity condition of the likelihood, evaluated directly on the data: the difference
# between tls and lstsq (the dilution) is matched to 1e-8 of itself, or to a hundred roundings
# of entries of order 1 where it is itself that small.
STATIONARITY_RTOL = 1e-8
ROUNDING_ATOL = 1e-14


def noisy(n, *, rng, reference_noise, sensor_noise, offset=None):
    """A recording of MATRIX with different noise on the two sensors."""
    exact = ma.simulate(n, misalignment=MATRIX, offset=offset, field=FIELD_NT, rng=rng)
    reference = exact.reference + rng.normal(0.0, reference_noise, exact.reference.shape)
    sensor = exact.sensor + rng.normal(0.0, sensor_noise, exact.sensor.shape)
    return reference, sensor


def mean_errors(model, method, *, reference_noise=MEMS_NOISE_NT, sensor_noise=MEMS_NOISE_NT, **kw):
    """Mean error of the matrix (and offset) over TRIALS fits, and its standard error."""
    truth = MATRIX.ravel() if model == "linear" else np.concatenate([MATRIX.ravel(), OFFSET_NT])
    offset = OFFSET_NT if model == "affine" else None
    errors, variances = [], []
    for trial in range(TRIALS):
        rng = np.random.default_rng([SEED, trial])
        reference, sensor = noisy(
            N_BIAS,
            rng=rng,
            reference_noise=reference_noise,
            sensor_noise=sensor_noise,
            offset=offset,
        )
        fit = ma.fit_alignment(reference, sensor, model=model, method=method, **kw)
        errors.append(fit.parameters - truth)
        variances.append(np.diag(fit.covariance))
    standard_error = np.sqrt(np.mean(variances, axis=0) / TRIALS)
    return np.mean(errors, axis=0), standard_error


@pytest.mark.parametrize("model", ["linear", "affine"])
def test_tls_is_unbiased_at_one_percent_noise_and_lstsq_is_not(model):
    tls, tls_se = mean_errors(model, "tls")
    assert np.abs(tls / tls_se).max() < BIAS_Z, f"tls mean error / se: {tls / tls_se}"
    lstsq, lstsq_se = mean_errors(model, "lstsq")
    z = lstsq / lstsq_se
    assert np.abs(z[:9]).max() > 2 * BIAS_Z, f"lstsq mean error / se: {z}"
    # The regression dilution of magalign.eiv: H G₀ (G₀ + N σ² I)⁻¹ - H ≈ -3 σ² / F² H.
    predicted = -3 * MEMS_NOISE_NT**2 / FIELD_NT**2 * MATRIX.ravel()
    residual_z = (lstsq[:9] - predicted) / lstsq_se[:9]
    assert np.abs(residual_z).max() < BIAS_Z, f"lstsq bias beyond dilution: {residual_z}"


def test_known_noise_ratio_removes_the_bias():
    # A fluxgate reference (50 nT) and a MEMS sensor (500 nT): ratio 10.
    kw = {"reference_noise": 50.0, "sensor_noise": MEMS_NOISE_NT}
    mean, se = mean_errors("linear", "tls", noise_ratio=10.0, **kw)
    assert np.abs(mean / se).max() < BIAS_Z, f"mean error / se: {mean / se}"
    equal, equal_se = mean_errors("linear", "tls", **kw)  # assumes equal noise: biased
    assert np.abs(equal / equal_se).max() > BIAS_Z


@pytest.mark.parametrize("model", ["linear", "affine"])
def test_exact_data_recovered(model, table1):
    offset = OFFSET_NT if model == "affine" else None
    sim = ma.simulate(2000, misalignment=table1, offset=offset, rng=0)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model=model, method="tls")
    assert fit.method == "tls"
    np.testing.assert_allclose(fit.matrix, table1, atol=EXACT_ATOL)
    np.testing.assert_allclose(fit.offset, sim.truth.offset, atol=EXACT_ATOL * FIELD_NT)


@pytest.mark.parametrize("noise_ratio", [None, 0.0, 3.0])
def test_rotation_tls_is_wahba(noise_ratio):
    sim = ma.simulate(1000, misalignment=[0.3, -0.1, 0.2], noise=50.0, rng=4)
    wahba = ma.fit_alignment(sim.reference, sim.sensor, model="rotation", method="lstsq")
    tls = ma.fit_alignment(
        sim.reference, sim.sensor, model="rotation", method="tls", noise_ratio=noise_ratio
    )
    np.testing.assert_array_equal(tls.matrix, wahba.matrix)
    np.testing.assert_array_equal(tls.covariance, wahba.covariance)


def test_noise_ratio_zero_is_least_squares():
    sim = ma.simulate(1000, noise=MEMS_NOISE_NT, rng=5)
    lstsq = ma.fit_alignment(sim.reference, sim.sensor, method="lstsq")
    tls = ma.fit_alignment(sim.reference, sim.sensor, method="tls", noise_ratio=0.0)
    np.testing.assert_array_equal(tls.matrix, lstsq.matrix)


@pytest.mark.parametrize("model", ["linear", "affine"])
def test_digits_kept_at_high_snr(model):
    # At field / noise = 1e6 tls and lstsq agree to far below the standard error: the solve on
    # the anchored moments loses nothing to the 1e12 dynamic range of the joint moments.
    offset = OFFSET_NT if model == "affine" else None
    sim = ma.simulate(100_000, noise=FIELD_NT / 1e6, offset=offset, rng=6)
    lstsq = ma.fit_alignment(sim.reference, sim.sensor, model=model, method="lstsq")
    tls = ma.fit_alignment(sim.reference, sim.sensor, model=model, method="tls")
    difference = np.abs(tls.parameters - lstsq.parameters) / lstsq.stderr
    assert difference.max() < HIGH_SNR_STDERR_FRACTION


@pytest.mark.parametrize("snr", [1e2, 1e6])
def test_tls_is_the_stationary_point_of_the_likelihood(snr):
    # The gradient of tr[(I + H Hᵀ)⁻¹ S(H)] vanishes where H G - Σ r sᵀ = S W H, i.e. where
    # tls - lstsq = S W H G⁻¹ (magalign.eiv): the regression dilution, 3e-4 at 1e2 and 3e-12
    # at 1e6, to be matched to rounding.
    sim = ma.simulate(100_000, misalignment=MATRIX, noise=FIELD_NT / snr, rng=12)
    lstsq = ma.fit_alignment(sim.reference, sim.sensor, method="lstsq")
    tls = ma.fit_alignment(sim.reference, sim.sensor, method="tls", noise_ratio=1.0)
    h = tls.matrix
    residuals = sim.reference - sim.sensor @ h.T
    predicted = (
        residuals.T
        @ residuals
        @ np.linalg.inv(np.eye(3) + h @ h.T)
        @ h
        @ np.linalg.inv(sim.sensor.T @ sim.sensor)
    )
    np.testing.assert_allclose(
        tls.matrix - lstsq.matrix,
        predicted,
        rtol=STATIONARITY_RTOL,
        atol=ROUNDING_ATOL,
    )


def test_chunked_reduction_gives_the_same_fit():
    sim = ma.simulate(10_000, noise=MEMS_NOISE_NT, offset=OFFSET_NT, rng=7)
    whole = ma.fit_alignment(
        sim.reference, sim.sensor, model="affine", method="tls", noise_ratio=1.0
    )
    chunks = [
        (sim.reference[start : start + 1500], sim.sensor[start : start + 1500], None)
        for start in range(0, 10_000, 1500)
    ]
    from_chunk = alignment_moments("affine", "tls")
    moments = reduce(lambda chunk, **hints: from_chunk(*chunk, **hints), chunks)
    chunked = solve_alignment(moments, model="affine", method="tls", noise_ratio=1.0)
    np.testing.assert_allclose(chunked.matrix, whole.matrix, rtol=0, atol=1e-13)
    np.testing.assert_allclose(chunked.offset, whole.offset, rtol=0, atol=1e-9)
    np.testing.assert_allclose(chunked.covariance, whole.covariance, rtol=1e-9)


def test_zero_weights_drop_samples():
    sim = ma.simulate(4000, noise=MEMS_NOISE_NT, rng=8)
    weights = np.zeros(4000)
    weights[::2] = 1.0
    weighted = ma.fit_alignment(sim.reference, sim.sensor, method="tls", weights=weights)
    subset = ma.fit_alignment(sim.reference[::2], sim.sensor[::2], method="tls")
    np.testing.assert_allclose(weighted.matrix, subset.matrix, rtol=0, atol=1e-13)
    assert weighted.n_samples == 2000


def test_tls_reports_its_residuals_and_covariance():
    sim = ma.simulate(5000, noise=MEMS_NOISE_NT, rng=9)
    fit = ma.fit_alignment(sim.reference, sim.sensor, method="tls")
    # Residuals r - H s carry σ_r² + σ_s² |h_a|² per component.
    expected = MEMS_NOISE_NT * np.sqrt(1.0 + np.sum(sim.truth.matrix**2, axis=1))
    np.testing.assert_allclose(fit.residual_rms, expected, rtol=0.03)
    assert fit.covariance.shape == (9, 9)
    assert fit.degrees_of_freedom == 5000 - 3


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"method": "lstsq", "noise_ratio": 2.0},
            r"`noise_ratio` is the errors-in-variables assumption of method='tls'",
        ),
        ({"method": "quadratic", "noise_ratio": 2.0}, r"`noise_ratio` is the errors-in-var"),
        ({"method": "tls", "noise_ratio": -1.0}, r"`noise_ratio` to be a ratio >= 0"),
        ({"method": "tls", "noise_ratio": float("nan")}, r"`noise_ratio` to be a ratio >= 0"),
        ({"method": "tls", "noise_ratio": "one"}, r"`noise_ratio` to be a number"),
        ({"method": "ml"}, r"Unknown `method` 'ml'; expected one of 'lstsq', 'quadratic'.*'tls'"),
    ],
)
def test_bad_arguments_are_refused(kwargs, message):
    sim = ma.simulate(100, noise=1.0, rng=10)
    with pytest.raises(ValueError, match=message):
        ma.fit_alignment(sim.reference, sim.sensor, **kwargs)


def test_planar_recording_refused_as_for_lstsq(planar_readings):
    with pytest.raises(ma.DegenerateDataError, match=r"h13, h23, h33"):
        ma.fit_alignment(planar_readings, planar_readings, method="tls")


def test_tls_fit_round_trips_through_a_file(tmp_path):
    sim = ma.simulate(300, misalignment=[0.01, 0.0, 0.02], noise=1.0, rng=77)
    fit = ma.fit_alignment(sim.reference, sim.sensor, method="tls")
    ma.save(fit, tmp_path / "tls.json")
    assert ma.load(tmp_path / "tls.json") == fit
