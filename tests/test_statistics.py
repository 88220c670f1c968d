"""Seeded Monte Carlo checks of the reported uncertainty against the observed spread.

Each model is fitted to TRIALS independent simulations (Table 1 or a rotation, 1 nT noise on
every component of both sensors, 50,000 nT field, N_SAMPLES orientations). The errors against
the known truth are compared with what each fit's own covariance predicts. The tolerances are
set from the sampling distribution of the statistics under the hypothesis that the reported
covariance is right, so each check has a stated false-failure rate: the probability that a
correct implementation fails it for an unlucky choice of seed. The seeds are fixed, so a run is
reproducible; the rates say how much luck a pass relies on.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import magalign as ma

TRIALS = 1000
N_SAMPLES = 500
NOISE_NT = 1.0
FIELD_NT = 50_000.0
SEED = 20_240_611
OFFSET_NT = np.array([250.0, -120.0, 40.0])
EULER_RAD = np.array([0.2, -0.3, 0.1])

# The brief's criterion: the RMS error over all trials and parameters of a group is within 10%
# of sqrt(mean of the reported variances). Under a correct covariance C the mean squared error
# is a weighted sum of chi-squares with, by Satterthwaite, nu = TRIALS tr(C)^2 / tr(C^2)
# degrees of freedom: nu ~ 5,000 for the nine h_ij, ~1,700 for the three (correlated) offsets,
# ~3,000 for the Euler angles, so 10% is more than 5 standard deviations (1/sqrt(2 nu) <= 1.7%).
# The test checks that the false-failure rate this implies stays below RMS_FALSE_FAILURE_MAX.
RMS_RTOL = 0.10
RMS_FALSE_FAILURE_MAX = 1e-6

# Per parameter, sum over trials of (error / sigma)^2 is chi-square with TRIALS degrees of
# freedom; with a two-sided false-failure rate of 1e-6 per parameter (24 parameters in all:
# 2.4e-5 for the whole file) the observed RMS / reported stderr must lie in these bounds,
# about [0.89, 1.11] for 1000 trials.
PER_PARAMETER_FALSE_FAILURE = 1e-6
STD_RATIO_LOW, STD_RATIO_HIGH = np.sqrt(
    stats.chi2.ppf([PER_PARAMETER_FALSE_FAILURE / 2, 1 - PER_PARAMETER_FALSE_FAILURE / 2], TRIALS)
    / TRIALS
)
# Mean error per parameter (bias) within this many standard errors of the mean: the two-sided
# normal quantile at the same per-parameter false-failure rate (4.89).
BIAS_Z = stats.norm.isf(PER_PARAMETER_FALSE_FAILURE / 2)
# The errors whitened by each fit's full covariance, e^T C^-1 e, sum over trials to a
# chi-square with TRIALS * P degrees of freedom; one two-sided bound per model at 1e-6.
WHITENED_FALSE_FAILURE = 1e-6
# The paper's estimator must be worse than least squares by more than this many standard
# errors of the measured ratio (one-sided 2.9e-7 if the two were equally good).
RATIO_Z = 5.0

MODELS = {
    "linear": {},
    "affine": {"offset": OFFSET_NT},
    "rotation": {"misalignment": EULER_RAD},
}


def true_parameters(model: str, truth: ma.SimulationTruth) -> np.ndarray:
    if model == "rotation":
        return EULER_RAD
    if model == "affine":
        return np.concatenate([truth.matrix.ravel(), truth.offset])
    return truth.matrix.ravel()


class Trials:
    """Errors and reported covariances of one model over all trials."""

    def __init__(self, model: str):
        errors, covariances, quadratic_errors = [], [], []
        for trial in range(TRIALS):
            sim = ma.simulate(
                N_SAMPLES,
                noise=NOISE_NT,
                field=FIELD_NT,
                rng=[SEED, trial],
                **MODELS[model],
            )
            fit = ma.fit_alignment(sim.reference, sim.sensor, model=model)
            assert fit.covariance is not None
            errors.append(fit.parameters - true_parameters(model, sim.truth))
            covariances.append(fit.covariance)
            if model == "linear":
                paper = ma.fit_alignment(sim.reference, sim.sensor, method="quadratic")
                quadratic_errors.append(paper.matrix.ravel() - sim.truth.matrix.ravel())
        self.errors = np.array(errors)  # (TRIALS, P)
        self.covariances = np.array(covariances)  # (TRIALS, P, P)
        self.quadratic_errors = np.array(quadratic_errors)  # (TRIALS, 9) for "linear"
        self.mean_covariance = self.covariances.mean(axis=0)
        self.names = ma.PARAMETER_NAMES[model]


@pytest.fixture(scope="module")
def trials():
    cache: dict[str, Trials] = {}

    def get(model: str) -> Trials:
        if model not in cache:
            cache[model] = Trials(model)
        return cache[model]

    return get


GROUPS = {
    "linear": {"h": slice(0, 9)},
    "affine": {"h": slice(0, 9), "offset": slice(9, 12)},
    "rotation": {"euler": slice(0, 3)},
}
GROUP_CASES = [(model, group) for model, groups in GROUPS.items() for group in groups]


def rms_false_failure_rate(covariance: np.ndarray) -> float:
    """P(|observed RMS / predicted - 1| > RMS_RTOL) under a correct covariance (Satterthwaite)."""
    nu = TRIALS * np.trace(covariance) ** 2 / np.trace(covariance @ covariance)
    low, high = (1 - RMS_RTOL) ** 2, (1 + RMS_RTOL) ** 2
    return float(stats.chi2.cdf(low * nu, nu) + stats.chi2.sf(high * nu, nu))


@pytest.mark.parametrize(("model", "group"), GROUP_CASES)
def test_rms_error_matches_reported_covariance(trials, model, group):
    result = trials(model)
    part = GROUPS[model][group]
    observed = np.sqrt(np.mean(result.errors[:, part] ** 2))
    covariance = result.mean_covariance[part, part]
    predicted = np.sqrt(np.mean(np.diag(covariance)))
    assert rms_false_failure_rate(covariance) < RMS_FALSE_FAILURE_MAX
    assert observed == pytest.approx(predicted, rel=RMS_RTOL), (
        f"{model} {group}: observed RMS error {observed:.4g}, reported {predicted:.4g}"
    )


@pytest.mark.parametrize("model", list(MODELS))
def test_stderr_matches_observed_spread_per_parameter(trials, model):
    result = trials(model)
    observed = np.sqrt(np.mean(result.errors**2, axis=0))
    reported = np.sqrt(np.diag(result.mean_covariance))
    ratios = observed / reported
    bad = [
        f"{name}: {ratio:.3f}"
        for name, ratio in zip(result.names, ratios, strict=True)
        if not STD_RATIO_LOW <= ratio <= STD_RATIO_HIGH
    ]
    assert not bad, (
        f"observed / reported stderr outside [{STD_RATIO_LOW:.3f}, {STD_RATIO_HIGH:.3f}]: {bad}"
    )


@pytest.mark.parametrize("model", list(MODELS))
def test_estimates_are_unbiased(trials, model):
    result = trials(model)
    mean = result.errors.mean(axis=0)
    standard_error = np.sqrt(np.diag(result.mean_covariance) / TRIALS)
    z = mean / standard_error
    bad = [
        f"{name}: z = {value:.2f}"
        for name, value in zip(result.names, z, strict=True)
        if abs(value) > BIAS_Z
    ]
    assert not bad, f"mean error beyond {BIAS_Z:.2f} standard errors: {bad}"


@pytest.mark.parametrize("model", list(MODELS))
def test_full_covariance_whitens_the_errors(trials, model):
    # Checks the correlations too (strong in the affine model, between rows through H Hᵀ).
    result = trials(model)
    n_parameters = result.errors.shape[1]
    whitened = np.einsum(
        "ti,ti->t",
        result.errors,
        np.linalg.solve(result.covariances, result.errors[:, :, None])[:, :, 0],
    )
    dof = TRIALS * n_parameters
    low, high = stats.chi2.ppf([WHITENED_FALSE_FAILURE / 2, 1 - WHITENED_FALSE_FAILURE / 2], dof)
    assert low <= whitened.sum() <= high, (
        f"{model}: mean e^T C^-1 e = {whitened.mean():.3f}, expected {n_parameters}"
    )


def test_least_squares_beats_the_papers_method(trials, record_property):
    result = trials("linear")
    lstsq = np.mean(result.errors**2, axis=1)  # per-trial mean squared error
    paper = np.mean(result.quadratic_errors**2, axis=1)
    ratio = np.sqrt(paper.mean() / lstsq.mean())
    # Delta method on the paired trials for log(ratio) = (log mean(paper) - log mean(lstsq)) / 2.
    gradient = np.stack([1 / paper.mean(), -1 / lstsq.mean()]) / 2
    covariance = np.cov(np.stack([paper, lstsq])) / TRIALS
    se_log_ratio = float(np.sqrt(gradient @ covariance @ gradient))
    message = (
        f"RMS error of the paper's method / direct least squares = {ratio:.3f} "
        f"(± {ratio * se_log_ratio:.3f}; {N_SAMPLES} samples, {NOISE_NT} nT noise, "
        f"{FIELD_NT:.0f} nT field, {TRIALS} trials)"
    )
    print(message)
    record_property("quadratic_over_lstsq_rms_ratio", round(ratio, 4))
    assert np.log(ratio) > RATIO_Z * se_log_ratio, message
