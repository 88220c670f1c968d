"""Seeded Monte Carlo check of fit_intrinsic's reported covariance against the observed spread.

Each model is fitted to TRIALS[model] independent simulated sensors (a fluxgate's errors drawn
afresh each trial: offsets up to 500 nT, gains within 2%, axes up to 1° off; N_SAMPLES
orientations of a 50,000 nT field; 1 nT noise on every raw component). The errors against the
truth (in magalign's symmetric gauge: the polar factor P) are compared with each fit's own
covariance. Every tolerance is set from the sampling distribution of the statistic under the
hypothesis that the reported covariance is right, so each check has a stated false-failure rate:
the chance that a correct implementation fails it for an unlucky seed. The seeds are fixed.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.linalg import polar

import magalign as ma

FIELD_NT = 50_000.0
TRIALS = {"ellipsoid": 1000, "diagonal": 500, "sphere": 500}
N_SAMPLES = 400
NOISE_NT = 1.0
SEED = 20_250_301

# Per parameter, Σ (error / stderr)² over T trials is chi-square with T degrees of freedom (the
# stderr is estimated from ~400 residuals, which widens the tails by well under 1%): with a
# two-sided false-failure rate of 1e-6 per parameter (19 parameters: 1.9e-5 for the file) the
# observed RMS error over the reported stderr must lie within these bounds, about [0.86, 1.16]
# for 1000 trials, and wider for the 500 trials of the sphere and diagonal models.
PER_PARAMETER_FALSE_FAILURE = 1e-6
# The mean error of each parameter (bias) within this many standard errors of the mean: the
# two-sided normal quantile at the same rate (4.89).
BIAS_Z = stats.norm.isf(PER_PARAMETER_FALSE_FAILURE / 2)
# Whitened by each fit's full covariance, eᵀ C⁻¹ e summed over trials is chi-square with T·p
# degrees of freedom: one two-sided bound per model at 1e-6.
WHITENED_FALSE_FAILURE = 1e-6


def simulate_sensor(rng: np.random.Generator, model: str) -> tuple[np.ndarray, np.ndarray]:
    """Raw readings of one tumbled sensor, and its true parameters in magalign's gauge."""
    offset = rng.uniform(-500.0, 500.0, 3)
    gains = 1.0 + rng.uniform(-0.02, 0.02, 3)
    sensitivity = np.diag(gains)  # raw = K @ field + offset
    if model == "sphere":
        sensitivity = gains[0] * np.eye(3)
    if model == "ellipsoid":
        # Axes up to 1° from orthogonal: a lower-triangular shear of small angles.
        skew = np.tril(np.deg2rad(rng.uniform(-1.0, 1.0, (3, 3))), -1)
        sensitivity = sensitivity @ (np.eye(3) + np.sin(skew))
    u = rng.standard_normal((N_SAMPLES, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    raw = FIELD_NT * u @ sensitivity.T + offset + rng.normal(0.0, NOISE_NT, (N_SAMPLES, 3))
    _, symmetric = polar(np.linalg.inv(sensitivity))  # K⁻¹ = R P: P is the truth
    matrix = {"ellipsoid": symmetric[np.triu_indices(3)], "diagonal": np.diag(symmetric)}
    return raw, np.concatenate([offset, matrix.get(model, symmetric[:1, 0])])


def ratio_bounds(trials: int) -> tuple[float, float]:
    low, high = stats.chi2.ppf(
        [PER_PARAMETER_FALSE_FAILURE / 2, 1 - PER_PARAMETER_FALSE_FAILURE / 2], trials
    )
    return np.sqrt(low / trials), np.sqrt(high / trials)


@pytest.fixture(scope="module", params=sorted(TRIALS))
def trials(request):
    model = request.param
    rng = np.random.default_rng([SEED, sorted(TRIALS).index(model)])
    errors, covariances = [], []
    for _ in range(TRIALS[model]):
        raw, truth = simulate_sensor(rng, model)
        fit = ma.fit_intrinsic(raw, field=FIELD_NT, model=model)
        assert fit.converged
        errors.append(fit.parameters - truth)
        covariances.append(fit.covariance)
    return model, np.array(errors), np.array(covariances)


def test_false_failure_rates_are_small():
    # The stated rates, summed over every check of this file, stay far below one in 10,000.
    parameters = sum(len(ma.models.INTRINSIC_PARAMETER_NAMES[m]) for m in TRIALS)
    total = 2 * parameters * PER_PARAMETER_FALSE_FAILURE + len(TRIALS) * WHITENED_FALSE_FAILURE
    assert total < 1e-4


def test_reported_stderr_matches_the_observed_spread(trials):
    model, errors, covariances = trials
    stderr = np.sqrt(np.einsum("tii->ti", covariances))
    observed = np.sqrt(np.mean((errors / stderr) ** 2, axis=0))
    low, high = ratio_bounds(len(errors))
    names = ma.models.INTRINSIC_PARAMETER_NAMES[model]
    assert np.all((observed > low) & (observed < high)), dict(zip(names, observed, strict=True))


def test_estimates_are_unbiased(trials):
    model, errors, covariances = trials
    stderr = np.sqrt(np.einsum("tii->ti", covariances))
    z = (errors / stderr).mean(axis=0) * np.sqrt(len(errors))
    names = ma.models.INTRINSIC_PARAMETER_NAMES[model]
    assert np.all(np.abs(z) < BIAS_Z), dict(zip(names, z, strict=True))


def test_whitened_errors_follow_chi_square(trials):
    # The correlations matter too (the offset and the gains are correlated for a cap of
    # directions; here, over a full tumble, they are nearly independent).
    model, errors, covariances = trials
    whitened = np.einsum(
        "ti,ti->t", errors, np.linalg.solve(covariances, errors[..., None])[..., 0]
    )
    dof = errors.size
    low, high = stats.chi2.ppf([WHITENED_FALSE_FAILURE / 2, 1 - WHITENED_FALSE_FAILURE / 2], dof)
    assert low < whitened.sum() < high, (model, whitened.sum() / dof)
