"""The Cramér-Rao bound (``magalign.crlb``): closed forms, an independent Jacobian, Monte Carlo.

Closed forms use readings spread exactly evenly over the sphere (the vertices of an
icosahedron, a spherical 2-design: ``Σ s sᵀ = N F² I / 3``), for which the bound of the
rotation's turn vector is ``3 σ_eff² / (2 N F²)`` per component and that of the linear model is
``Σ ⊗ 3 I / (N F²)``. The Monte Carlo checks that the maximum-likelihood estimators attain the
bound: the sum over trials of ``e^T B^-1 e`` (``B`` the bound of that trial's noise-free
readings) inside its two-sided 99% chi-square interval, a false-failure rate of 1% per case on
fixed seeds.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

import magalign as ma
from magalign.estimators.bound import ROTATION_TOLERANCE, Bound

FIELD_NT = 50_000.0
# Agreement of two float64 evaluations of the same closed form, a few rounding errors of the
# 3×3 and 12×12 inversions.
CLOSED_FORM_RTOL = 1e-10
# Central differences with a step of 1e-6 rad have a truncation error of order step² (1e-12)
# and a rounding error of order eps / step (1e-10) relative to the derivative.
JACOBIAN_RTOL = 1e-7
# A fit's covariance estimates the noise from N_LARGE residuals: its variances carry a relative
# sampling error of sqrt(2 / N) = 0.6%; 4% is more than six of those.
FIT_AGREEMENT_RTOL = 0.04
N_LARGE = 50_000
TRIALS = 1000
N_SAMPLES = 300
SEED = 20_250_502
COVERAGE = 0.99


def assert_covariance_close(actual: np.ndarray, expected: np.ndarray, rtol: float) -> None:
    """Equal to ``rtol`` relative to the largest variance (covariances may be exactly zero)."""
    scale = float(np.max(np.abs(np.diag(expected))))
    np.testing.assert_allclose(actual, expected, rtol=rtol, atol=rtol * scale)


def icosahedron(repeats: int = 1) -> np.ndarray:
    """The 12 vertices of an icosahedron on the sphere of radius FIELD_NT, ``repeats`` times."""
    phi = (1.0 + np.sqrt(5.0)) / 2.0
    vertices = []
    for a in (-1.0, 1.0):
        for b in (-phi, phi):
            vertices += [(0.0, a, b), (a, b, 0.0), (b, 0.0, a)]
    unit = np.array(vertices) / np.sqrt(1.0 + phi**2)
    return np.tile(FIELD_NT * unit, (repeats, 1))


def test_icosahedron_is_evenly_spread():
    readings = icosahedron()
    np.testing.assert_allclose(
        readings.T @ readings, len(readings) * FIELD_NT**2 / 3 * np.eye(3), atol=1e-6
    )


@pytest.mark.parametrize("reference_noise", [None, 0.3, 2.0])
def test_rotation_bound_closed_form(reference_noise):
    readings = icosahedron(50)
    n = len(readings)
    sensor_noise = 1.0
    sigma_r = sensor_noise if reference_noise is None else reference_noise
    effective = sigma_r**2 + sensor_noise**2
    expected = 3 * effective / (2 * n * FIELD_NT**2)
    rotation = ma.euler_to_matrix(0.7, -0.4, 1.9)  # any rotation: U = R G Rᵀ stays isotropic
    bound = ma.crlb(
        readings,
        noise=sensor_noise,
        reference_noise=reference_noise,
        matrix=rotation,
        model="rotation",
    )
    assert_covariance_close(bound.turn_covariance, expected * np.eye(3), CLOSED_FORM_RTOL)
    assert_covariance_close(bound.residual_covariance, effective * np.eye(3), 1e-12)
    assert bound.model == "rotation"
    assert bound.parameter_names == ("alpha", "beta", "gamma")
    assert bound.n_samples == n


def test_euler_bound_near_identity_is_the_turn_bound():
    # At the identity T is the permutation [e_z, e_y, e_x]: (δα, δβ, δγ) turn about z, y, x,
    # each with the same closed-form variance; near it T is a permutation to first order.
    readings = icosahedron(50)
    expected = 3 * 2.0 / (2 * len(readings) * FIELD_NT**2)
    exact = ma.crlb(readings, noise=1.0, model="rotation")
    assert_covariance_close(exact.covariance, expected * np.eye(3), CLOSED_FORM_RTOL)
    np.testing.assert_allclose(exact.stderr, np.sqrt(expected), rtol=CLOSED_FORM_RTOL)
    angles = np.array([1e-3, -2e-3, 5e-4])
    near = ma.crlb(readings, noise=1.0, matrix=ma.euler_to_matrix(*angles), model="rotation")
    # (TᵀT)⁻¹ departs from I by sin(beta) off the diagonal and sin²(beta) on it.
    np.testing.assert_allclose(near.covariance, expected * np.eye(3), atol=3e-3 * expected)


def test_linear_bound_closed_form(table1):
    readings = icosahedron(40)
    n = len(readings)
    sigma_s, sigma_r = 1.5, 0.5
    bound = ma.crlb(readings, noise=sigma_s, reference_noise=sigma_r, model="linear", matrix=table1)
    residual = sigma_r**2 * np.eye(3) + sigma_s**2 * table1 @ table1.T
    expected = np.kron(residual, 3 / (n * FIELD_NT**2) * np.eye(3))  # Σ ⊗ G⁻¹, row by row
    assert_covariance_close(bound.covariance, expected, CLOSED_FORM_RTOL)
    assert_covariance_close(bound.residual_covariance, residual, 1e-12)
    assert bound.turn_covariance is None
    assert bound.parameter_names == ma.PARAMETER_NAMES["linear"]


def test_affine_bound_closed_form(table1):
    readings = icosahedron(40)  # zero mean: the offset decouples from the matrix
    n = len(readings)
    bound = ma.crlb(readings, noise=1.0, model="affine", matrix=table1)
    residual = np.eye(3) + table1 @ table1.T
    assert_covariance_close(bound.covariance[9:, 9:], residual / n, CLOSED_FORM_RTOL)
    np.testing.assert_allclose(bound.covariance[:9, 9:], 0.0, atol=1e-12 * residual.max() / n)
    assert_covariance_close(
        bound.covariance[:9, :9],
        np.kron(residual, 3 / (n * FIELD_NT**2) * np.eye(3)),
        CLOSED_FORM_RTOL,
    )


def test_euler_bound_matches_a_numerical_jacobian():
    # Independent of the turn-vector algebra: J = Σ D_iᵀ Σ⁻¹ D_i with D_i the Jacobian of
    # R(alpha, beta, gamma) s_i in the Euler angles, by central differences.
    rng = np.random.default_rng(3)
    readings = rng.standard_normal((400, 3)) * [30_000.0, 20_000.0, 40_000.0]
    angles = np.array([0.4, -0.7, 1.1])
    sigma = np.sqrt(1.0**2 + 0.5**2)
    step = 1e-6
    jacobian = np.empty((len(readings), 3, 3))
    for k in range(3):
        offset = np.zeros(3)
        offset[k] = step
        difference = ma.euler_to_matrix(*(angles + offset)) - ma.euler_to_matrix(*(angles - offset))
        jacobian[:, :, k] = readings @ (difference / (2 * step)).T
    information = np.einsum("nai,naj->ij", jacobian, jacobian) / sigma**2
    bound = ma.crlb(
        readings,
        noise=1.0,
        reference_noise=0.5,
        matrix=ma.euler_to_matrix(*angles),
        model="rotation",
    )
    assert_covariance_close(bound.covariance, np.linalg.inv(information), JACOBIAN_RTOL)


@pytest.mark.parametrize("model", ["linear", "affine", "rotation"])
@pytest.mark.parametrize("method", ["lstsq", "tls"])
def test_bound_agrees_with_a_fits_covariance(model, method):
    # At high SNR a fit's first-order covariance is the bound evaluated at the estimate.
    rotation = ma.euler_to_matrix(0.2, -0.3, 0.1)
    matrix = rotation if model == "rotation" else 1.02 * rotation
    sim = ma.simulate(N_LARGE, misalignment=matrix, noise=1.0, rng=11)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method)
    bound = ma.crlb(sim.sensor, noise=1.0, model=model, matrix=fit.matrix)
    assert_covariance_close(fit.covariance, bound.covariance, FIT_AGREEMENT_RTOL)


def noise_free_trials(model: str, method: str, noise: float, stream: int) -> np.ndarray:
    """``e^T B^-1 e`` per trial, with B the bound of the trial's noise-free readings.

    ``stream`` separates the seeds of the cases, so that they are independent checks.
    """
    rotation = ma.euler_to_matrix(0.05, -0.03, 0.02)
    matrix = rotation if model == "rotation" else 1.02 * rotation
    parameters = np.array([0.05, -0.03, 0.02]) if model == "rotation" else matrix.ravel()
    values = np.empty(TRIALS)
    for trial in range(TRIALS):
        rng = np.random.default_rng([SEED, stream, trial])
        exact = ma.simulate(N_SAMPLES, misalignment=matrix, field=FIELD_NT, rng=rng)
        reference = exact.reference + rng.normal(0.0, noise, exact.reference.shape)
        sensor = exact.sensor + rng.normal(0.0, noise, exact.sensor.shape)
        fit = ma.fit_alignment(reference, sensor, model=model, method=method)
        bound = ma.crlb(exact.sensor, noise=noise, model=model, matrix=matrix)
        error = fit.parameters - parameters
        values[trial] = error @ np.linalg.solve(bound.covariance, error)
    return values


MONTE_CARLO_CASES = [
    ("rotation", "lstsq", 1.0),  # Wahba: the maximum likelihood, fluxgate noise
    ("rotation", "lstsq", 500.0),  # and MEMS noise, 1% of the field
    ("linear", "lstsq", 1.0),  # least squares at 1/50,000: its bias is 1e-4 stderr
    ("linear", "tls", 500.0),  # errors in variables at 1%: unbiased, efficient
]


@pytest.mark.parametrize(("model", "method", "noise"), MONTE_CARLO_CASES)
def test_maximum_likelihood_attains_the_bound(model, method, noise):
    stream = MONTE_CARLO_CASES.index((model, method, noise))
    values = noise_free_trials(model, method, noise, stream)
    dof = TRIALS * len(ma.PARAMETER_NAMES[model])
    low, high = stats.chi2.ppf([(1 - COVERAGE) / 2, (1 + COVERAGE) / 2], dof)
    assert low <= values.sum() <= high, (
        f"{model}/{method}, noise {noise} nT: mean e^T B^-1 e = {values.mean():.3f}, "
        f"expected {dof // TRIALS}"
    )


def test_the_papers_method_stays_above_the_bound():
    values = noise_free_trials("linear", "quadratic", 1.0, len(MONTE_CARLO_CASES))[:200]
    low = stats.chi2.ppf((1 + COVERAGE) / 2, 200 * 9)
    assert values.sum() > low, f"mean e^T B^-1 e = {values.mean():.3f}"


def test_bound_at_gimbal_lock_gives_the_turn_only():
    readings = icosahedron(10)
    bound = ma.crlb(
        readings, noise=1.0, matrix=ma.euler_to_matrix(0.3, np.pi / 2, 0.0), model="rotation"
    )
    assert bound.covariance is None
    assert bound.stderr is None
    assert bound.turn_covariance.shape == (3, 3)


def test_bound_is_frozen():
    bound = ma.crlb(icosahedron(), noise=1.0, model="rotation")
    assert isinstance(bound, Bound)
    with pytest.raises(AttributeError):
        bound.model = "linear"


def test_measured_readings_understate_the_bound_by_three_sigma_squared_over_f_squared():
    rng = np.random.default_rng(5)
    readings = icosahedron(2000)
    noise = 500.0
    measured = readings + rng.normal(0.0, noise, readings.shape)
    exact = ma.crlb(readings, noise=noise, model="linear").stderr
    approximate = ma.crlb(measured, noise=noise, model="linear").stderr
    ratio = np.mean(approximate**2 / exact**2)
    assert ratio == pytest.approx(1 - 3 * noise**2 / FIELD_NT**2, abs=2e-3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"noise": -1.0}, r"`noise` to be a standard deviation >= 0"),
        ({"noise": float("nan")}, r"`noise` to be a standard deviation >= 0"),
        ({"noise": 1.0, "reference_noise": -0.1}, r"`reference_noise` to be a standard"),
        ({"noise": 0.0}, r"residual covariance .* singular"),
        ({"noise": 1.0, "model": "quadratic"}, r"Unknown `model` 'quadratic'"),
        ({"noise": 1.0, "matrix": np.eye(2)}, r"`matrix` to have shape \(3, 3\)"),
        (
            {"noise": 1.0, "model": "rotation", "matrix": 1.01 * np.eye(3)},
            r"`matrix` to be a rotation",
        ),
        (
            {"noise": 1.0, "model": "rotation", "matrix": np.diag([1.0, 1.0, -1.0])},
            r"`matrix` to be a rotation",
        ),
        (
            {"noise": 1.0, "reference_noise": 0.0, "model": "linear", "matrix": np.zeros((3, 3))},
            r"residual covariance .* singular",
        ),
    ],
)
def test_bad_arguments_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ma.crlb(icosahedron(), **kwargs)


def test_rotation_tolerance_admits_seven_digits():
    rounded = np.round(ma.euler_to_matrix(0.3, 0.2, 0.1), 7)
    assert np.abs(rounded.T @ rounded - np.eye(3)).max() < ROTATION_TOLERANCE
    ma.crlb(icosahedron(), noise=1.0, matrix=rounded, model="rotation")


def test_bad_readings_are_refused():
    with pytest.raises(ValueError, match=r"`sensor` to have shape \(N, 3\), got \(12, 2\)"):
        ma.crlb(icosahedron()[:, :2], noise=1.0, model="rotation")
    with pytest.raises(ValueError, match=r"at least 3 readings"):
        ma.crlb(icosahedron()[:2], noise=1.0, model="linear")


def test_planar_readings_have_no_finite_bound(planar_readings):
    with pytest.raises(ma.DegenerateDataError, match=r"h13, h23, h33"):
        ma.crlb(planar_readings, noise=1.0, model="linear")
    # A rotation is determined by two directions: the plane is enough.
    assert np.isfinite(ma.crlb(planar_readings, noise=1.0, model="rotation").stderr).all()
    with pytest.raises(ma.DegenerateDataError, match=r"rotation about that direction"):
        ma.crlb(np.tile([[0.0, 0.0, FIELD_NT]], (10, 1)), noise=1.0, model="rotation")
