"""Normalised estimation error squared (NEES) of every alignment fit that reports a covariance.

For each model and method, TRIALS seeded simulations are fitted and each error against the
truth is whitened by that fit's own covariance: ``e_t^T C_t^-1 e_t``. If the covariance is
right and the errors Gaussian, the sum over trials is chi-square with ``TRIALS * p`` degrees of
freedom (``p`` parameters), and the test asks for it inside the two-sided 99% interval: a
false-failure rate of 1% per case for a correct implementation. The seeds are fixed, so a run
is reproducible; the rate says how much luck a pass relies on (about 10% that one of the 10
cases would fail on some other seed).

The covariance is estimated from the residuals with ``nu = N_SAMPLES - k`` degrees of freedom,
so the mean NEES is larger than ``p`` by about ``nu / (nu - 4)`` (Hotelling's inflation for a
3×3 noise covariance estimated from the same fit): 0.8% at N_SAMPLES = 500, a sixth of the
interval's half-width for the linear model.

Two signal-to-noise ratios (field ÷ noise): the paper's fluxgate (50,000 nT, 1 nT) for every
method, and MEMS sensors (noise 1% of the field) for the estimators whose covariance holds
there: errors in variables (``"tls"``) and the rotation (Wahba's estimate is its maximum
likelihood). Least squares of the linear and affine models is left out at 1%: its bias of
``3 σ² / F²`` is 0.3 standard errors at 500 samples and grows as their square root, so no
fixed N tests its covariance there (``tests/test_eiv.py`` measures the bias instead).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import magalign as ma

TRIALS = 1000
N_SAMPLES = 500
FIELD_NT = 50_000.0
SEED = 20_250_501
# The paper's fluxgate case and a MEMS sensor (noise 1% of the field), nT.
FLUXGATE_NOISE_NT = 1.0
MEMS_NOISE_NT = 500.0
# A realistic pair: a few degrees' misalignment, 2% relative gain, a 300 nT-scale offset.
EULER_RAD = np.array([0.05, -0.03, 0.02])
GAIN = 1.02
OFFSET_NT = np.array([300.0, -150.0, 60.0])
# Two-sided 99% interval of the sum of NEES over all trials.
COVERAGE = 0.99

LEAST_SQUARES_CASES = [("linear", "lstsq"), ("affine", "lstsq"), ("rotation", "lstsq")]
EIV_CASES = [("linear", "tls"), ("affine", "tls"), ("rotation", "tls")]
CASES = [
    *[(model, method, FLUXGATE_NOISE_NT) for model, method in LEAST_SQUARES_CASES + EIV_CASES],
    ("linear", "quadratic", FLUXGATE_NOISE_NT),  # the paper's method, first-order covariance
    *[(model, method, MEMS_NOISE_NT) for model, method in [*EIV_CASES, ("rotation", "lstsq")]],
]


def truth(model: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(matrix, offset, parameters)`` the recording of ``model`` is simulated with."""
    rotation = ma.euler_to_matrix(*EULER_RAD)
    if model == "rotation":
        return rotation, np.zeros(3), EULER_RAD
    matrix = GAIN * rotation
    if model == "affine":
        return matrix, OFFSET_NT, np.concatenate([matrix.ravel(), OFFSET_NT])
    return matrix, np.zeros(3), matrix.ravel()


def nees(model: str, method: str, noise: float) -> np.ndarray:
    """``e^T C^-1 e`` of each trial, shape ``(TRIALS,)``; each case has its own seeds."""
    stream = CASES.index((model, method, noise))
    matrix, offset, parameters = truth(model)
    values = np.empty(TRIALS)
    for trial in range(TRIALS):
        sim = ma.simulate(
            N_SAMPLES,
            misalignment=matrix,
            offset=offset,
            noise=noise,
            field=FIELD_NT,
            rng=[SEED, stream, trial],
        )
        fit = ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method)
        assert fit.covariance is not None
        error = fit.parameters - parameters
        values[trial] = error @ np.linalg.solve(fit.covariance, error)
    return values


@pytest.mark.parametrize(
    ("model", "method", "noise"),
    CASES,
    ids=[f"{model}-{method}-snr{FIELD_NT / noise:.0f}" for model, method, noise in CASES],
)
def test_nees_inside_its_chi_square_interval(model, method, noise):
    values = nees(model, method, noise)
    p = len(ma.PARAMETER_NAMES[model])
    dof = TRIALS * p
    low, high = stats.chi2.ppf([(1 - COVERAGE) / 2, (1 + COVERAGE) / 2], dof)
    assert low <= values.sum() <= high, (
        f"{model}/{method} at field/noise {FIELD_NT / noise:.0f}: mean NEES "
        f"{values.mean():.3f}, expected {p} (99% interval of the mean "
        f"[{low / TRIALS:.3f}, {high / TRIALS:.3f}])"
    )
