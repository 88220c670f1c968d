"""Covariances of alignment fits whose residuals are correlated in time (batch means).

Each case simulates TRIALS recordings of N_SAMPLES rows in time order, fits them, and whitens
each error against the truth by that fit's own covariance (NEES). Where the residuals are
independent the fit must keep the independent-residual covariance (its NEES is chi-square);
where they are correlated it must switch to the batch-means covariance, whose NEES follows
Hotelling's T² with ``nu = B - 1`` degrees of freedom (``B`` batches):
``nu q / (nu - q + 1) · F(q, nu - q + 1)``, of mean ``nu q / (nu - q - 1)``. The mean over
trials is asked to lie within SIGMAS Monte-Carlo standard deviations of that mean, widened by
the batch-means bias of the simulated correlation (a batch of ``L`` rows of AR(1) residuals
with coefficient ``rho`` underestimates their long-run variance by about
``2 rho / (L (1 - rho²))``).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal, stats

import magalign as ma
from magalign.estimators.alignment import alignment_moments, solve_alignment
from magalign.estimators.long_run import BATCHES
from magalign.reductions import accumulate

TRIALS = 200
N_SAMPLES = 16_384
FIELD_NT = 50_000.0
NOISE_NT = 20.0
SEED = 20_261_216
EULER_RAD = np.array([0.02, -0.01, 0.03])
SIGMAS = 4.0


def turning_field(n: int, rng: np.random.Generator) -> np.ndarray:
    """A field of FIELD_NT turning smoothly over the sphere, ``(n, 3)`` nT, in time order."""
    t = np.linspace(0.0, 1.0, n)
    angles = np.stack([7.0 * t, 3.0 * t + 0.4, 5.0 * t], axis=1) * 2.0 * np.pi
    directions = np.stack(
        [
            np.sin(angles[:, 0]) * np.cos(angles[:, 1]),
            np.sin(angles[:, 0]) * np.sin(angles[:, 2]),
            np.cos(angles[:, 0]),
        ],
        axis=1,
    )
    directions += 0.05 * rng.normal(size=(1, 3))
    return FIELD_NT * directions / np.linalg.norm(directions, axis=1, keepdims=True)


def ar1(n: int, rho: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """AR(1) noise ``(n, 3)`` of stationary standard deviation ``sigma``."""
    drive = rng.normal(scale=sigma * np.sqrt(1.0 - rho**2), size=(n, 3))
    start = rng.normal(scale=sigma, size=(1, 3))
    return signal.lfilter([1.0], [1.0, -rho], drive, axis=0, zi=rho * start)[0]


def smooth(n: int, width: int, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """A smooth error ``(n, 3)`` along the path: white noise through two boxcars of ``width``.

    Its autocorrelation reaches zero at a lag of ``2 width`` samples; standard deviation
    ``sigma``.
    """
    kernel = np.convolve(np.ones(width), np.ones(width))
    kernel /= np.sqrt(np.sum(kernel**2))
    drive = rng.normal(scale=sigma, size=(n + kernel.size - 1, 3))
    return signal.fftconvolve(drive, kernel[:, None], mode="valid", axes=0)


def recording(model: str, rho: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(reference, sensor)`` of one trial with AR(1) reference noise (rho 0: white)."""
    field = turning_field(N_SAMPLES, rng)
    matrix = ma.euler_to_matrix(*EULER_RAD)
    if model == "linear":
        matrix = 1.01 * matrix
    sensor = field @ np.linalg.inv(matrix).T
    reference = field + (
        ar1(N_SAMPLES, rho, NOISE_NT, rng) if rho else rng.normal(scale=NOISE_NT, size=field.shape)
    )
    return reference, sensor + rng.normal(scale=1.0, size=sensor.shape)


def parameters(model: str) -> np.ndarray:
    matrix = ma.euler_to_matrix(*EULER_RAD)
    return EULER_RAD if model == "rotation" else (1.01 * matrix).ravel()


def nees_and_kinds(model: str, rho: float) -> tuple[np.ndarray, list[str]]:
    rng = np.random.default_rng([SEED, int(rho * 100), len(model)])
    nees, kinds = [], []
    for _ in range(TRIALS):
        reference, sensor = recording(model, rho, rng)
        fit = ma.fit_alignment(reference, sensor, model=model, method="lstsq")
        error = fit.parameters - parameters(model)
        nees.append(float(error @ np.linalg.solve(fit.covariance, error)))
        kinds.append(fit.covariance_kind)
    return np.array(nees), kinds


def hotelling_mean_and_sd(q: int, nu: int) -> tuple[float, float]:
    scale = nu * q / (nu - q + 1)
    f = stats.f(q, nu - q + 1)
    return scale * float(f.mean()), scale * float(f.std())


@pytest.mark.parametrize("model", ["rotation", "linear"])
def test_white_residuals_keep_the_independent_covariance(model):
    nees, kinds = nees_and_kinds(model, 0.0)
    # False alarms at CORRELATION_SIGMAS = 3: about 0.2 % under the chi-square approximation.
    switched = sum(kind != "independent" for kind in kinds)
    assert switched <= max(2, int(0.02 * TRIALS)), kinds
    q = parameters(model).size
    kept = nees[[kind == "independent" for kind in kinds]]
    interval = stats.chi2(kept.size * q).interval(0.99)
    assert interval[0] < kept.sum() < interval[1]


@pytest.mark.parametrize("model", ["rotation", "linear"])
def test_correlated_residuals_get_a_batch_means_covariance_that_holds(model):
    rho = 0.9
    nees, kinds = nees_and_kinds(model, rho)
    assert all(kind == f"jackknife over {BATCHES} batches" for kind in kinds)
    q = parameters(model).size
    mean, sd = hotelling_mean_and_sd(q, BATCHES - 1)
    batch_rows = N_SAMPLES / BATCHES
    bias = 2.0 * rho / (batch_rows * (1.0 - rho**2))
    tolerance = SIGMAS * sd / np.sqrt(TRIALS) + bias * mean
    assert abs(nees.mean() - mean) < tolerance, (nees.mean(), mean, tolerance)


def test_correlated_residuals_shrink_the_effective_samples():
    rng = np.random.default_rng(SEED)
    rho = 0.9
    reference, sensor = recording("rotation", rho, rng)
    fit = ma.fit_alignment(reference, sensor, model="rotation", method="lstsq")
    # AR(1) reference noise: the long-run factor of the scores is (1 + rho) / (1 - rho) = 19,
    # measured from 32 batches to about sqrt(2 / (3 · 31)) = 15 % (times a few for safety).
    factor = (1 + rho) / (1 - rho)
    assert fit.effective_samples == pytest.approx(N_SAMPLES / factor, rel=0.5)
    assert fit.n_samples == N_SAMPLES


def test_rows_declared_out_of_time_order_keep_the_independent_covariance():
    rng = np.random.default_rng(SEED + 1)
    reference, sensor = recording("rotation", 0.9, rng)
    moments = accumulate(alignment_moments("rotation", "lstsq"), reference, sensor)
    ordered = solve_alignment(moments, model="rotation", method="lstsq")
    unordered = solve_alignment(moments, model="rotation", method="lstsq", time_ordered=False)
    assert ordered.covariance_kind.startswith("jackknife")
    assert unordered.covariance_kind == "independent (rows not in time order)"
    assert unordered.effective_samples == N_SAMPLES
    np.testing.assert_array_equal(ordered.matrix, unordered.matrix)
    assert np.all(ordered.stderr > 2.0 * unordered.stderr)
    # The same through the fit's own keyword, robust fits included.
    again = ma.fit_alignment(
        reference, sensor, model="rotation", method="lstsq", time_ordered=False
    )
    assert again.covariance_kind == unordered.covariance_kind
    robust = ma.fit_alignment(
        reference, sensor, model="rotation", method="lstsq", loss="huber", time_ordered=False
    )
    assert robust.covariance_kind == unordered.covariance_kind


def test_few_rows_cannot_measure_a_correlation():
    rng = np.random.default_rng(SEED + 2)
    field = turning_field(600, rng)
    fit = ma.fit_alignment(
        field + rng.normal(size=field.shape), field, model="rotation", method="lstsq"
    )
    assert fit.covariance_kind == "independent (too few rows for batches)"


def test_the_choice_survives_the_json_round_trip():
    rng = np.random.default_rng(SEED + 3)
    reference, sensor = recording("rotation", 0.9, rng)
    fit = ma.fit_alignment(reference, sensor, model="rotation", method="lstsq")
    again = ma.Alignment.from_json(fit.to_json())
    assert again.covariance_kind == fit.covariance_kind
    assert again.effective_samples == pytest.approx(fit.effective_samples)


def test_a_smooth_field_error_along_the_path_gets_a_covariance_that_holds():
    # A field error that varies smoothly along the path (a room's field not quite uniform),
    # 5x the white noise: correlated over 2 x 64 samples.
    width = 64
    rng = np.random.default_rng([SEED, 7])
    nees = []
    for _ in range(TRIALS):
        field = turning_field(N_SAMPLES, rng)
        sensor = field @ ma.euler_to_matrix(*EULER_RAD)  # reference = R @ sensor
        reference = field + smooth(N_SAMPLES, width, 5 * NOISE_NT, rng)
        reference += rng.normal(scale=NOISE_NT, size=field.shape)
        fit = ma.fit_alignment(reference, sensor, model="rotation", method="lstsq")
        assert fit.covariance_kind.startswith("jackknife")
        error = fit.euler - EULER_RAD
        nees.append(float(error @ np.linalg.solve(fit.covariance, error)))
    mean, sd = hotelling_mean_and_sd(3, BATCHES - 1)
    # Batch-length bias: about (correlation length) / (batch length), here 2 width / 512.
    bias = 2 * width / (N_SAMPLES / BATCHES)
    assert abs(np.mean(nees) - mean) < SIGMAS * sd / np.sqrt(TRIALS) + bias * mean, np.mean(nees)


def test_the_papers_method_is_scaled_by_the_long_run_factor():
    rng = np.random.default_rng(SEED + 5)
    reference, sensor = recording("linear", 0.9, rng)
    fit = ma.fit_alignment(reference, sensor, model="linear", method="quadratic")
    independent = ma.fit_alignment(
        reference, sensor, model="linear", method="quadratic", time_ordered=False
    )
    assert fit.covariance_kind.startswith("first order, scaled by the long-run factor")
    factor = N_SAMPLES / fit.effective_samples
    np.testing.assert_allclose(fit.covariance, factor * independent.covariance, rtol=1e-9)
    # AR(1) with rho = 0.9: a factor near (1 + rho) / (1 - rho) = 19.
    assert 19 / 2 < factor < 19 * 2
