"""Gauss-Newton over rows of 3-vector residuals (estimators/row_fit.py): its estimate and errors.

The model is a turn and a scale of known vectors, ``y_t = s · R(θ) x_t + e_t``: nonlinear in
the turn, with residuals white or correlated in time (AR(1) per component). The reported
covariance must hold in both cases: over seeded repetitions the normalised error ``eᵀ C⁻¹ e``
averages the number of parameters (4), within the chi-square's spread, and the jackknife
is reported where, and only where, the residuals are correlated.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from magalign.estimators.row_fit import fit_rows
from magalign.rotation import skew

N = 8000
BATCHES = 32
TRUTH = np.array([0.02, -0.01, 0.03, 1.05])  # rotation vector (rad) and scale
REPEATS = 120


def _vectors(rng: np.random.Generator) -> np.ndarray:
    # Directions that wander smoothly over the sphere, as a turning sensor's do.
    t = np.arange(N) / 100.0
    angles = np.stack([0.7 * t, 0.3 * np.sin(0.5 * t), 0.9 * t + rng.uniform(0, 6)], axis=1)
    return Rotation.from_euler("zyx", angles).apply([1.0, 0.0, 0.0]) * 100.0


def _model(x: np.ndarray, y: np.ndarray):
    def model(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rotation = Rotation.from_rotvec(theta[:3]).as_matrix()
        mapped = x @ rotation.T
        residuals = y - theta[3] * mapped
        jacobian = np.empty((x.shape[0], 3, 4))
        # d(R x)/dδ for a left turn R ← exp([δ]×) R is -[R x]×; accurate near the truth.
        jacobian[:, :, :3] = theta[3] * _skews(mapped)
        jacobian[:, :, 3] = -mapped
        return residuals, jacobian

    return model


def _skews(vectors: np.ndarray) -> np.ndarray:
    out = np.zeros((vectors.shape[0], 3, 3))
    for k in range(3):
        out[:, :, k] = np.cross(vectors, np.eye(3)[k])
    return out


def _noise(rng: np.random.Generator, rho: float) -> np.ndarray:
    white = rng.standard_normal((N, 3))
    if rho == 0.0:
        return white
    # x_t = rho x_{t-1} + sqrt(1 - rho²) w_t, started in its stationary distribution.
    white[0] /= np.sqrt(1.0 - rho**2)
    return np.asarray(lfilter([np.sqrt(1.0 - rho**2)], [1.0, -rho], white, axis=0))


def _fit(seed: int, rho: float):
    rng = np.random.default_rng(seed)
    x = _vectors(rng)
    rotation = Rotation.from_rotvec(TRUTH[:3]).as_matrix()
    y = TRUTH[3] * x @ rotation.T + 0.5 * _noise(rng, rho)
    return fit_rows(_model(x, y), np.array([0.0, 0.0, 0.0, 1.0]))


def _error(fit) -> np.ndarray:
    # The turn's error as a rotation vector (the parametrisation is a rotation vector too).
    turn = Rotation.from_rotvec(fit.parameters[:3]) * Rotation.from_rotvec(TRUTH[:3]).inv()
    return np.append(turn.as_rotvec(), fit.parameters[3] - TRUTH[3])


def test_the_skew_matrices_are_the_cross_product():
    vector = np.array([1.0, -2.0, 0.5])
    assert np.allclose(_skews(vector[None])[0], skew(vector))


@pytest.mark.parametrize(("rho", "correlated"), [(0.0, False), (0.9, True)])
def test_errors_hold_for_white_and_correlated_residuals(rho, correlated):
    nees = []
    kinds = []
    for seed in range(REPEATS):
        fit = _fit(seed, rho)
        assert fit.converged
        error = _error(fit)
        nees.append(float(error @ np.linalg.solve(fit.covariance, error)))
        kinds.append(fit.long_run.correlated)
    mean = float(np.mean(nees))
    # The mean of REPEATS chi-square(4) values lies within 3 sqrt(8 / REPEATS) of 4. With the
    # jackknife's covariance the normalised error is Hotelling's T² of B - 1 degrees of
    # freedom, of mean 4 (B - 1) / (B - 4 - 2); and batches of L rows correlated over
    # tau = rho / (1 - rho) rows understate the variance by about 1 - 2 tau / L.
    spread = 3.0 * np.sqrt(8.0 / REPEATS)
    expected = 4.0
    if correlated:
        tau = rho / (1.0 - rho)
        expected = 4.0 * (BATCHES - 1) / (BATCHES - 6) / (1.0 - 2.0 * tau * BATCHES / N)
    assert 4.0 - spread < mean < expected * (1.0 + spread / 4.0), mean
    found = float(np.mean(kinds))
    if correlated:
        assert found > 0.95
    else:
        assert found < 0.05


def test_the_independent_errors_would_be_too_small_under_correlation():
    # AR(1) with rho = 0.9 has a long-run factor (1 + rho) / (1 - rho) = 19 per component.
    nees = []
    for seed in range(40):
        fit = _fit(seed, 0.9)
        error = _error(fit)
        nees.append(float(error @ np.linalg.solve(fit.independent_covariance, error)))
    assert np.mean(nees) > 4.0 * 10.0


def test_unordered_rows_report_the_independent_covariance():
    rng = np.random.default_rng(3)
    x = _vectors(rng)
    y = x + 0.5 * rng.standard_normal((N, 3))
    fit = fit_rows(_model(x, y), np.array([0.0, 0.0, 0.0, 1.0]), time_ordered=False)
    assert fit.long_run.kind == "independent (rows not in time order)"
    assert np.array_equal(fit.covariance, fit.independent_covariance)


def test_a_bad_start_is_halved_into_convergence():
    rng = np.random.default_rng(4)
    x = _vectors(rng)
    rotation = Rotation.from_rotvec(TRUTH[:3]).as_matrix()
    y = TRUTH[3] * x @ rotation.T + 0.5 * rng.standard_normal((N, 3))
    fit = fit_rows(_model(x, y), np.array([0.4, -0.3, 0.2, 0.6]))
    assert fit.converged
    assert np.allclose(fit.parameters, TRUTH, atol=1e-3)
    assert fit.residual_rms == pytest.approx(np.full(3, 0.5), rel=0.1)
