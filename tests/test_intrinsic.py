"""fit_intrinsic: recovery of injected sensor errors, models, weights, chunks, refusals, warnings.

The truth is stated in magalign's gauge: a sensor with ``raw = K @ field + offset`` is
calibrated by any ``M_true = R K⁻¹`` (R a rotation); the symmetric one that magalign reports is
the factor ``P`` of the polar decomposition ``K⁻¹ = R P``, and that is what is compared.
"""

from __future__ import annotations

import contextlib
import re
import warnings

import numpy as np
import pytest
from scipy.linalg import polar
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import magalign as ma
from magalign import models
from magalign.estimators import intrinsic
from magalign.reductions.quadric import QuadricScatter

FIELD_NT = 50_000.0
# Exact data: Levenberg-Marquardt converges quadratically to the rounding of float64; the brief
# asks for 1e-9 (matrix entries, dimensionless, and the offset relative to the field).
EXACT_ATOL = 1e-9
# Recovered parameters within this many reported standard errors. Each case has 9 (or 6, 4)
# parameters, so a correct implementation fails a case by chance with probability
# 1 - 0.9973^9 = 2.4% at most; the seeds are fixed, so the outcome is reproducible.
WITHIN_STDERR = 3.0
# The same optimum as scipy's least_squares (trust-region reflective, tolerances 1e-15) on the
# same residuals: both stop within a small fraction of a standard error of it.
SAME_OPTIMUM_STDERR = 1e-2
# Chunked and whole fits see the same sums, added in another order: rounding only.
CHUNKED_RTOL = 1e-9

MODELS = ("ellipsoid", "diagonal", "sphere")


def sensor_errors(rng: np.random.Generator, model: str = "ellipsoid"):
    """A fluxgate's errors: offsets up to 500 nT, gains within 2%, axes up to 1° off."""
    offset = rng.uniform(-500.0, 500.0, 3)
    gains = 1.0 + rng.uniform(-0.02, 0.02, 3)
    if model == "sphere":
        gains = np.full(3, gains[0])
    skew = np.deg2rad(rng.uniform(-1.0, 1.0, 3)) if model == "ellipsoid" else np.zeros(3)
    # Sensor axes as columns in the field's frame: y off x by skew[0]; z off the xy-plane.
    axes = np.array(
        [
            [1.0, np.sin(skew[0]), np.sin(skew[1])],
            [0.0, np.cos(skew[0]), np.sin(skew[2])],
            [0.0, 0.0, 1.0],
        ]
    )
    axes /= np.linalg.norm(axes, axis=0)
    sensitivity = np.diag(gains) @ axes.T  # raw = K @ field + offset
    return sensitivity, offset


def directions(rng: np.random.Generator, n: int) -> np.ndarray:
    u = rng.standard_normal((n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def simulate_sensor(rng, n=2000, noise=1.0, model="ellipsoid", field=FIELD_NT):
    """Raw readings of a tumbled sensor and the true parameters in magalign's gauge."""
    sensitivity, offset = sensor_errors(rng, model)
    b = field * directions(rng, n)
    raw = b @ sensitivity.T + offset + rng.normal(0.0, noise, (n, 3))
    _, symmetric = polar(np.linalg.inv(sensitivity))  # K⁻¹ = R P
    if model == "ellipsoid":
        gains = symmetric[np.triu_indices(3)]
    elif model == "diagonal":
        gains = np.diag(symmetric)
    else:
        gains = symmetric[:1, 0]
    return raw, np.concatenate([offset, gains]), symmetric


@contextlib.contextmanager
def no_calibration_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error", ma.CalibrationWarning)
        yield


# --- Recovery ---------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_noise_free_recovery_is_exact(model, seed):
    raw, truth, symmetric = simulate_sensor(np.random.default_rng(seed), 500, 0.0, model)
    with no_calibration_warning():
        fit = ma.fit_intrinsic(raw, field=FIELD_NT, model=model)
    assert fit.converged
    np.testing.assert_allclose(fit.matrix, symmetric, rtol=0, atol=EXACT_ATOL)
    np.testing.assert_allclose(fit.offset, truth[:3], rtol=0, atol=EXACT_ATOL * FIELD_NT)
    np.testing.assert_allclose(
        np.linalg.norm(fit.apply(raw), axis=1), FIELD_NT, rtol=EXACT_ATOL, atol=0
    )
    assert fit.residual_rms < EXACT_ATOL * FIELD_NT
    assert fit.magnitude_spread < EXACT_ATOL


@pytest.mark.parametrize(
    ("model", "noise", "seed"),
    [
        ("ellipsoid", 0.1, 11),
        ("ellipsoid", 1.0, 12),
        ("ellipsoid", 0.5, 13),
        ("diagonal", 1.0, 14),
        ("sphere", 1.0, 15),
    ],
)
def test_parameters_within_three_standard_errors(model, noise, seed):
    raw, truth, _ = simulate_sensor(np.random.default_rng(seed), 3000, noise, model)
    with no_calibration_warning():
        fit = ma.fit_intrinsic(raw, field=FIELD_NT, model=model)
    assert fit.parameter_names == ma.models.INTRINSIC_PARAMETER_NAMES[model]
    assert fit.converged
    z = (fit.parameters - truth) / fit.stderr
    assert np.all(np.abs(z) < WITHIN_STDERR), dict(zip(fit.parameter_names, z, strict=True))
    # The noise is seen for what it is: the radial residual of 3-D noise of `noise` nT.
    assert fit.residual_rms == pytest.approx(noise, rel=0.1)
    assert fit.degrees_of_freedom == 3000 - len(truth)
    assert fit.coverage == 1.0
    assert fit.condition_number < 2.0


def test_matrix_is_the_symmetric_factor_of_any_calibrating_matrix():
    # A sensor mounted turned by T reads K Tᵀ b + o: its calibrating matrices R' T K⁻¹ include
    # the turn, but their symmetric factor is that of K⁻¹ = R P (T K⁻¹ = (T R) P): the
    # calibration does not see how the sensor is mounted; the alignment does.
    turn = Rotation.from_euler("ZYX", [40.0, -25.0, 10.0], degrees=True).as_matrix()
    rng = np.random.default_rng(4)
    sensitivity, offset = sensor_errors(rng)
    b = FIELD_NT * directions(rng, 400)
    _, symmetric = polar(np.linalg.inv(sensitivity))
    for mounted in (sensitivity, sensitivity @ turn.T):
        fit = ma.fit_intrinsic(b @ mounted.T + offset, field=FIELD_NT)
        np.testing.assert_array_equal(fit.matrix, fit.matrix.T)
        assert np.all(np.linalg.eigvalsh(fit.matrix) > 0)
        np.testing.assert_allclose(fit.matrix, symmetric, rtol=0, atol=EXACT_ATOL)
        np.testing.assert_allclose(fit.offset, offset, rtol=0, atol=EXACT_ATOL * FIELD_NT)


def test_the_remaining_rotation_is_what_alignment_estimates():
    # Two sensors, each mounted turned (T_i) and with its own errors (K_i⁻¹ = R_i P_i), read
    # the same field b. Calibrated, c_i = P_i K_i T_i b = R_iᵀ T_i b: the intrinsic fits leave
    # the rotation c_0 = R_0ᵀ T_0 T_1ᵀ R_1 c_1, which the rotation alignment then recovers.
    rng = np.random.default_rng(5)
    b = FIELD_NT * directions(rng, 400)
    calibrated, rotations = [], []
    for angles in ([0.0, 0.0, 0.0], [3.0, -2.0, 1.5]):
        sensitivity, offset = sensor_errors(rng)
        turn = Rotation.from_euler("ZYX", angles, degrees=True).as_matrix()
        raw = b @ turn.T @ sensitivity.T + offset
        calibrated.append(ma.fit_intrinsic(raw, field=FIELD_NT).apply(raw))
        left, _ = polar(np.linalg.inv(sensitivity))
        rotations.append(left.T @ turn)
    expected = rotations[0] @ rotations[1].T
    alignment = ma.fit_alignment(calibrated[0], calibrated[1], model="rotation")
    np.testing.assert_allclose(alignment.matrix, expected, rtol=0, atol=EXACT_ATOL)


@pytest.mark.parametrize("model", MODELS)
def test_unknown_field_calibrates_to_unit_magnitude(model):
    raw, _, _ = simulate_sensor(np.random.default_rng(6), 1000, 0.3, model)
    counts = raw * 0.37 + 1000.0  # a raw sensor in counts: any scale, any offset
    unit = ma.fit_intrinsic(counts, model=model, unit="counts")
    assert unit.field is None
    assert unit.unit == "counts"
    assert np.linalg.norm(unit.apply(counts), axis=1).mean() == pytest.approx(1.0, abs=1e-6)
    scaled = ma.fit_intrinsic(counts, field=FIELD_NT, model=model, unit="counts")
    # The same fit to another target magnitude: the matrix scales, nothing else moves.
    np.testing.assert_allclose(scaled.matrix, FIELD_NT * unit.matrix, rtol=1e-9)
    np.testing.assert_allclose(scaled.offset, unit.offset, rtol=0, atol=1e-9 * 1000.0)
    assert scaled.magnitude_spread == pytest.approx(unit.magnitude_spread, rel=1e-6)
    assert scaled.residual_rms == pytest.approx(FIELD_NT * unit.residual_rms, rel=1e-6)


def test_same_optimum_as_scipy_least_squares():
    # An independent optimiser on the same residual, on readings far from spherical (gains
    # 0.6-1.6, a large offset): the maximum-likelihood estimate is one point.
    rng = np.random.default_rng(7)
    sensitivity = np.array([[1.6, 0.1, 0.05], [0.0, 0.6, -0.1], [0.0, 0.0, 1.1]])
    raw = directions(rng, 3000) @ sensitivity.T + [5.0, -2.0, 3.0]
    raw += rng.normal(0.0, 0.02, raw.shape)
    fit = ma.fit_intrinsic(raw)
    assert fit.iterations >= 1  # the algebraic start is not the optimum here

    def residuals(theta):
        return (
            np.linalg.norm(
                (raw - theta[:3]) @ models.intrinsic_matrix("ellipsoid", theta[3:]).T, axis=1
            )
            - 1.0
        )

    reference = least_squares(residuals, fit.parameters * 1.001, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert np.all(np.abs(fit.parameters - reference.x) < SAME_OPTIMUM_STDERR * fit.stderr)


@pytest.mark.parametrize("model", MODELS)
def test_covariance_is_the_gauss_newton_one_of_a_numerical_jacobian(model):
    # σ² (JᵀJ)⁻¹ with J by central differences of the residuals themselves, independent of
    # the analytic Jacobian: a wrong column would change the covariance, not the optimum.
    raw, _, _ = simulate_sensor(np.random.default_rng(30), 300, 1.0, model)
    fit = ma.fit_intrinsic(raw, field=FIELD_NT, model=model)

    def residuals(theta):
        matrix = models.intrinsic_matrix(model, theta[3:])
        return np.linalg.norm((raw - theta[:3]) @ matrix.T, axis=1) - FIELD_NT

    theta = fit.parameters
    steps = np.where(np.arange(theta.size) < 3, 1e-2, 1e-7)  # nT for the offset, 1 for M
    jacobian = np.stack(
        [
            (residuals(theta + step * unit) - residuals(theta - step * unit)) / (2 * step)
            for step, unit in zip(steps, np.eye(theta.size), strict=True)
        ],
        axis=1,
    )
    variance = residuals(theta) @ residuals(theta) / (len(raw) - theta.size)
    expected = variance * np.linalg.inv(jacobian.T @ jacobian)
    np.testing.assert_allclose(fit.covariance, expected, rtol=1e-4)


# --- Weights and chunks -----------------------------------------------------------------------


def test_zero_weight_drops_a_reading():
    raw, _, _ = simulate_sensor(np.random.default_rng(8), 1500, 1.0)
    weights = np.ones(len(raw))
    weights[::3] = 0.0
    raw_with_junk = raw.copy()
    raw_with_junk[::3] = [1e6, -1e6, 3e5]  # readings dropped by their weight cannot matter
    weighted = ma.fit_intrinsic(raw_with_junk, field=FIELD_NT, weights=weights)
    subset = ma.fit_intrinsic(raw[weights > 0], field=FIELD_NT)
    assert weighted.n_samples == subset.n_samples == 1000
    assert weighted.degrees_of_freedom == subset.degrees_of_freedom
    np.testing.assert_allclose(weighted.parameters, subset.parameters, rtol=1e-11)
    np.testing.assert_allclose(weighted.covariance, subset.covariance, rtol=1e-7)
    assert weighted.coverage == subset.coverage


def test_weights_are_relative():
    raw, _, _ = simulate_sensor(np.random.default_rng(9), 800, 1.0)
    rng = np.random.default_rng(10)
    weights = rng.uniform(0.5, 2.0, len(raw))
    once = ma.fit_intrinsic(raw, field=FIELD_NT, weights=weights)
    scaled = ma.fit_intrinsic(raw, field=FIELD_NT, weights=1000.0 * weights)
    np.testing.assert_allclose(scaled.parameters, once.parameters, rtol=1e-11)
    np.testing.assert_allclose(scaled.covariance, once.covariance, rtol=1e-7)
    assert scaled.residual_rms == pytest.approx(once.residual_rms, rel=1e-9)
    unweighted = ma.fit_intrinsic(raw, field=FIELD_NT)
    assert not np.allclose(once.parameters, unweighted.parameters, rtol=1e-12, atol=0)


@pytest.mark.parametrize("model", MODELS)
def test_chunked_fit_equals_the_whole(model):
    raw, _, _ = simulate_sensor(np.random.default_rng(11), 1000, 1.0, model)
    weights = np.random.default_rng(12).uniform(0.0, 1.0, len(raw))
    whole = ma.fit_intrinsic(raw, field=FIELD_NT, model=model, weights=weights)
    chunked = ma.fit_intrinsic(raw, field=FIELD_NT, model=model, weights=weights, chunk_rows=37)
    np.testing.assert_allclose(chunked.parameters, whole.parameters, rtol=CHUNKED_RTOL)
    np.testing.assert_allclose(chunked.covariance, whole.covariance, rtol=1e-6)
    assert chunked.n_samples == whole.n_samples
    assert chunked.coverage == whole.coverage


def test_scatter_merges_exactly_across_boxes():
    rng = np.random.default_rng(13)
    raw, _, _ = simulate_sensor(rng, 600, 1.0)
    first, second = raw[:100] * 0.5, raw[100:]  # very different boxes
    merged = QuadricScatter.from_chunk(first) + QuadricScatter.from_chunk(second)
    whole = QuadricScatter.from_chunk(np.concatenate([first, second]))
    np.testing.assert_array_equal(merged.centre, whole.centre)
    assert merged.scale == whole.scale
    assert merged.count == whole.count == 600
    np.testing.assert_allclose(merged.scatter, whole.scatter, rtol=1e-12, atol=1e-12 * 600)


# --- Refusals ---------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("readings_name", ["planar_readings", "cone_readings"])
def test_turn_about_one_axis_is_refused(model, readings_name, request):
    readings = request.getfixturevalue(readings_name) + np.array([120.0, -40.0, 60.0])
    readings = readings + np.random.default_rng(14).normal(0.0, 1.0, readings.shape)
    with pytest.raises(ma.DegenerateDataError) as caught:
        ma.fit_intrinsic(readings, field=FIELD_NT, model=model)
    message = str(caught.value)
    assert "hardly vary along the sensor's z axis" in message
    assert "a turn about one axis only" in message
    assert "the offset along it" in message
    assert "turn the sensor about its x or y axis as well" in message


def test_turns_about_two_axes_leave_the_ellipsoid_undetermined():
    # A turn about z and one about x, each a great circle: the quadric u₁u₃ vanishes on both,
    # so m13 is free; the diagonal model has no such entry and is determined.
    turn = np.linspace(0.0, 2.0 * np.pi, 300, endpoint=False)
    zero = np.zeros_like(turn)
    readings = FIELD_NT * np.concatenate(
        [
            np.stack([np.cos(turn), np.sin(turn), zero], 1),
            np.stack([zero, np.cos(turn), np.sin(turn)], 1),
        ]
    )
    readings += np.random.default_rng(15).normal(0.0, 1.0, readings.shape) + np.array(
        [80.0, 20.0, -30.0]
    )
    with pytest.raises(
        ma.DegenerateDataError, match=r"the combination \+1\.00 m13 .* not determined"
    ):
        ma.fit_intrinsic(readings, field=FIELD_NT)
    with pytest.warns(ma.CalibrationWarning, match="Poor coverage"):
        diagonal = ma.fit_intrinsic(readings, field=FIELD_NT, model="diagonal")
    np.testing.assert_allclose(diagonal.offset, [80.0, 20.0, -30.0], atol=1.0)


def hyperboloid(rng, n=3000, noise=0.0):
    """Points on x² + y² - z² = 1 (a hyperboloid of one sheet), |z| <= 1."""
    z = rng.uniform(-1.0, 1.0, n)
    longitude = rng.uniform(0.0, 2.0 * np.pi, n)
    radius = np.sqrt(1.0 + z * z)
    points = np.stack([radius * np.cos(longitude), radius * np.sin(longitude), z], axis=1)
    return points + rng.normal(0.0, noise, points.shape)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("noise", [0.0, 0.01, 0.05])
def test_hyperboloid_never_comes_back_as_a_calibration(model, noise):
    points = hyperboloid(np.random.default_rng(16), noise=noise) * 1e3 + [200.0, 0.0, -100.0]
    with pytest.raises((ma.FitError, ma.DegenerateDataError), match="hyperboloid"):
        ma.fit_intrinsic(points, model=model)


@pytest.mark.parametrize(("model", "minimum"), [("ellipsoid", 9), ("diagonal", 6), ("sphere", 4)])
def test_fewer_readings_than_parameters_are_refused(model, minimum):
    readings = FIELD_NT * directions(np.random.default_rng(17), minimum - 1)
    with pytest.raises(
        ma.DegenerateDataError, match=f"has {minimum} parameters and needs at least"
    ):
        ma.fit_intrinsic(readings, model=model)


def test_exactly_as_many_readings_as_parameters_are_refused():
    # Issue 9: no degree of freedom left is no calibration (it used to warn).
    readings = FIELD_NT * directions(np.random.default_rng(18), 4) + [10.0, 20.0, 30.0]
    with pytest.raises(ma.DegenerateDataError, match=r"needs at least 5 readings to estimate"):
        ma.fit_intrinsic(readings, field=FIELD_NT, model="sphere")
    readings = FIELD_NT * directions(np.random.default_rng(18), 5) + [10.0, 20.0, 30.0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = ma.fit_intrinsic(readings, field=FIELD_NT, model="sphere")
    assert any(str(warning.message).startswith("Poor coverage") for warning in caught)
    assert fit.degrees_of_freedom == 1
    np.testing.assert_allclose(fit.offset, [10.0, 20.0, 30.0], atol=1e-6)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_readings_are_refused(bad):
    readings = FIELD_NT * directions(np.random.default_rng(19), 50)
    readings[7, 1] = bad
    with pytest.raises(ValueError, match=r"`readings` contains 1 non-finite value\(s\).*row 7"):
        ma.fit_intrinsic(readings)


@pytest.mark.parametrize("scale", [1e300, 1e-70])
def test_readings_beyond_float64_are_refused(scale):
    readings = scale * directions(np.random.default_rng(20), 50)
    with pytest.raises(ValueError, match=r"outside 1e-60 to 1e\+60.*express them in another unit"):
        ma.fit_intrinsic(readings)


@pytest.mark.parametrize("shape", [(5, 4), (3,), (2, 5, 3), ()])
def test_wrong_shape_is_refused(shape):
    with pytest.raises(
        ValueError, match=re.escape(f"Expected `readings` to have shape (N, 3), got {shape}.")
    ):
        ma.fit_intrinsic(np.ones(shape))


@pytest.mark.parametrize("field", [0.0, -5.0, np.nan, np.inf, "strong", True, [1.0]])
def test_bad_field_is_refused(field):
    readings = FIELD_NT * directions(np.random.default_rng(21), 50)
    with pytest.raises(ValueError, match="Expected `field` to be a positive"):
        ma.fit_intrinsic(readings, field=field)


def test_unknown_model_and_bad_weights_are_refused():
    readings = FIELD_NT * directions(np.random.default_rng(22), 50)
    with pytest.raises(ValueError, match="Unknown `model` 'affine'; expected one of 'ellipsoid'"):
        ma.fit_intrinsic(readings, model="affine")
    with pytest.raises(ValueError, match="non-negative"):
        ma.fit_intrinsic(readings, weights=-np.ones(50))
    with pytest.raises(ValueError, match=r"shape \(50,\)"):
        ma.fit_intrinsic(readings, weights=np.ones(49))
    with pytest.raises(ma.DegenerateDataError, match=r"needs at least as many .*got 8"):
        ma.fit_intrinsic(readings, weights=np.r_[np.ones(8), np.zeros(42)])


def test_identical_readings_are_refused():
    with pytest.raises(ma.DegenerateDataError, match="all the same"):
        ma.fit_intrinsic(np.tile([100.0, 200.0, 300.0], (40, 1)))


def test_inputs_are_not_modified():
    raw, _, _ = simulate_sensor(np.random.default_rng(23), 200, 1.0)
    weights = np.ones(200)
    copies = raw.copy(), weights.copy()
    ma.fit_intrinsic(raw, field=FIELD_NT, weights=weights)
    np.testing.assert_array_equal(raw, copies[0])
    np.testing.assert_array_equal(weights, copies[1])


# --- Quality figures and warnings ------------------------------------------------------------


def test_full_tumble_has_full_coverage_and_no_warning():
    raw, _, _ = simulate_sensor(np.random.default_rng(24), 5000, 1.0)
    with no_calibration_warning():
        fit = ma.fit_intrinsic(raw, field=FIELD_NT)
    assert fit.coverage == 1.0
    assert fit.warnings == ()
    # Radial noise of 1 nT in 50,000 nT: the magnitude's relative spread is 2e-5.
    assert fit.magnitude_spread == pytest.approx(1.0 / FIELD_NT, rel=0.1)


def test_one_sided_recording_warns_of_poor_coverage():
    rng = np.random.default_rng(25)
    sensitivity, offset = sensor_errors(rng)
    u = directions(rng, 20000)
    u = u[u[:, 2] > 0.3][:3000]  # only the cap z > 0.3: 35% of the sphere, in 4 of 10 bands
    raw = FIELD_NT * u @ sensitivity.T + offset + rng.normal(0.0, 1.0, u.shape)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = ma.fit_intrinsic(raw, field=FIELD_NT)
    messages = [str(warning.message) for warning in caught]
    assert [warning.category for warning in caught] == [ma.CalibrationWarning] * 2
    assert re.match(r"Poor coverage: .* into 40% of the sphere", messages[1])
    assert messages[0].startswith("Weak excitation")  # the far side is a guess
    assert tuple(messages) == fit.warnings
    assert fit.coverage == 0.4
    assert any("Poor coverage" in note for note in fit.warnings)
    assert fit.condition_number > 10.0  # the cap's parameters are much less well determined


def test_non_convergence_is_reported(monkeypatch):
    rng = np.random.default_rng(26)
    sensitivity = np.array([[1.6, 0.1, 0.05], [0.0, 0.6, -0.1], [0.0, 0.0, 1.1]])
    raw = directions(rng, 2000) @ sensitivity.T + rng.normal(0.0, 0.02, (2000, 3))
    monkeypatch.setattr(intrinsic, "MAX_ITERATIONS", 1)
    with pytest.warns(ma.CalibrationWarning, match="did not converge in 1 iterations"):
        fit = ma.fit_intrinsic(raw)
    assert not fit.converged
    assert fit.iterations == 1
