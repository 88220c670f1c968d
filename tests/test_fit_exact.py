"""Noise-free recovery, independent references (scipy), chunked reductions and weights."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import magalign as ma
from magalign.estimators.alignment import alignment_moments, solve_alignment
from magalign.reductions._blocks import BLOCK_ROWS
from magalign.reductions.engine import accumulate

# A fit on exact data solves a well-conditioned system (readings over the whole sphere,
# condition ~1) with entries of 5e4 nT: the O(1) matrix entries come out to a few ulp;
# 1e-12 is the accuracy the paper's Table 1 reproduction promises.
MATRIX_ATOL = 1e-12
# The offset is an intercept next to readings of 5e4 nT: rounding of the readings,
# eps * 5e4 nT = 1.1e-11 nT, is its natural floor; allow a factor of 100.
OFFSET_ATOL_NT = 1e-9
# Residual sums and covariances are taken from residuals of ~1 nT beside readings of 5e4 nT:
# their relative rounding is about eps * B / sigma = 1e-11; allow a factor of 10.
DERIVED_RTOL = 1e-10
# Chunked moments are merged by the exact identity of magalign.moments, in another order of
# summation than one chunk: the matrix entries (O(1)) agree to a few ulp times the chunk count.
CHUNKED_MATRIX_ATOL = 1e-12
# scipy's align_vectors and the moment-based Wahba solution compute the same SVD from sums
# accumulated in different orders: agreement to ~10 ulp of O(1) entries.
SCIPY_ATOL = 1e-12
# apply() of a matrix good to MATRIX_ATOL on readings of 5e4 nT: three terms per component.
APPLY_ATOL_NT = 3 * MATRIX_ATOL * 5e4

pytestmark = pytest.mark.filterwarnings("error::magalign.CalibrationWarning")

MODEL_METHODS = [
    ("linear", "lstsq"),
    ("affine", "lstsq"),
    ("rotation", "lstsq"),
    ("linear", "quadratic"),
]
METHODS = ["lstsq", "quadratic"]
OFFSET = np.array([120.0, -75.0, 30.0])
SMALL_TURN = np.array([0.012, -0.021, 0.007])  # rad: a realistic mounting misalignment


def simulation_for(model: str, n: int, *, noise: float, rng: int) -> ma.Simulation:
    if model == "rotation":
        return ma.simulate(n, misalignment=SMALL_TURN, noise=noise, rng=rng)
    if model == "affine":
        return ma.simulate(n, offset=OFFSET, noise=noise, rng=rng)
    return ma.simulate(n, noise=noise, rng=rng)


def assert_same_fit(actual: ma.Alignment, expected: ma.Alignment) -> None:
    """Two fits of the same data by different summation orders agree to rounding."""
    np.testing.assert_allclose(actual.matrix, expected.matrix, rtol=0, atol=CHUNKED_MATRIX_ATOL)
    np.testing.assert_allclose(actual.offset, expected.offset, rtol=0, atol=OFFSET_ATOL_NT)
    np.testing.assert_allclose(actual.residual_rms, expected.residual_rms, rtol=DERIVED_RTOL)
    assert (actual.covariance is None) == (expected.covariance is None)
    if expected.covariance is not None:
        scale = np.abs(expected.covariance).max()
        np.testing.assert_allclose(
            actual.covariance, expected.covariance, rtol=0, atol=DERIVED_RTOL * scale
        )
    assert actual.condition_number == pytest.approx(expected.condition_number, rel=DERIVED_RTOL)
    assert actual.n_samples == expected.n_samples
    assert actual.degrees_of_freedom == expected.degrees_of_freedom
    assert (actual.model, actual.method) == (expected.model, expected.method)


# --- Noise-free recovery ----------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_recovers_table1_exactly(method, table1):
    sim = ma.simulate(200, rng=1)
    np.testing.assert_array_equal(sim.truth.matrix, table1)
    fit = ma.fit_alignment(sim.reference, sim.sensor, method=method)
    np.testing.assert_allclose(fit.matrix, table1, rtol=0, atol=MATRIX_ATOL)
    np.testing.assert_array_equal(fit.offset, np.zeros(3))
    assert (fit.model, fit.method, fit.n_samples) == ("linear", method, 200)
    np.testing.assert_allclose(fit.apply(sim.sensor), sim.reference, rtol=0, atol=APPLY_ATOL_NT)


SIGNED_MATRICES = {
    "negative-first-elements": [[-0.8, 0.75, 0.55], [-1.05, -0.95, 0.65], [-0.3, 1.35, -0.45]],
    "zero-first-elements": [[0.0, 0.75, 0.55], [0.0, -0.95, 0.65], [0.0, 1.35, 0.45]],
    "mixed": [[0.0, -0.75, 0.55], [-1.05, 0.0, 0.65], [0.3, -1.35, 0.0]],
    "all-negative-row": [[-0.8, -0.75, -0.55], [1.05, 0.95, 0.65], [0.3, 1.35, 0.45]],
    "rotation-90-about-z": ma.euler_to_matrix(np.pi / 2, 0.0, 0.0),
    "rotation-180-about-x": ma.euler_to_matrix(0.0, 0.0, np.pi),
    "identity": np.eye(3),
}


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", list(SIGNED_MATRICES))
def test_recovers_rows_of_any_sign(name, method):
    # The paper's h11 = sqrt(a1) cannot give h11 <= 0; the row must come out with its sign.
    matrix = np.asarray(SIGNED_MATRICES[name], dtype=float)
    sim = ma.simulate(200, misalignment=matrix, rng=2)
    fit = ma.fit_alignment(sim.reference, sim.sensor, method=method)
    np.testing.assert_allclose(fit.matrix, matrix, rtol=0, atol=MATRIX_ATOL)


def test_rotation_of_90_degrees_about_z_has_h11_zero():
    matrix = ma.euler_to_matrix(90.0, 0.0, 0.0, degrees=True)
    assert abs(matrix[0, 0]) < 1e-15
    sim = ma.simulate(100, misalignment=matrix, rng=3)
    for method in METHODS:
        fit = ma.fit_alignment(sim.reference, sim.sensor, method=method)
        np.testing.assert_allclose(fit.matrix, matrix, rtol=0, atol=MATRIX_ATOL)
        assert abs(fit.matrix[0, 0]) < MATRIX_ATOL


def test_affine_recovers_matrix_and_offset(table1):
    sim = ma.simulate(200, offset=OFFSET, rng=4)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model="affine")
    np.testing.assert_allclose(fit.matrix, table1, rtol=0, atol=MATRIX_ATOL)
    np.testing.assert_allclose(fit.offset, OFFSET, rtol=0, atol=OFFSET_ATOL_NT)
    np.testing.assert_allclose(
        fit.parameters, np.concatenate([table1.ravel(), OFFSET]), rtol=0, atol=OFFSET_ATOL_NT
    )
    # The linear model cannot absorb the offset: its residual is of the offset's size.
    linear = ma.fit_alignment(sim.reference, sim.sensor, model="linear")
    assert linear.residual_rms.max() > 10.0


def test_rotation_model_recovers_euler_angles():
    sim = ma.simulate(100, misalignment=SMALL_TURN, rng=5)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    np.testing.assert_allclose(fit.euler, SMALL_TURN, rtol=0, atol=MATRIX_ATOL)
    np.testing.assert_allclose(fit.parameters, SMALL_TURN, rtol=0, atol=MATRIX_ATOL)
    np.testing.assert_allclose(
        fit.matrix, ma.euler_to_matrix(*SMALL_TURN), rtol=0, atol=MATRIX_ATOL
    )


# --- The rotation model against scipy's Wahba solver ---------------------------------------


@pytest.mark.parametrize("noise", [0.0, 1.0, 300.0])
def test_rotation_model_agrees_with_scipy_align_vectors(noise):
    sim = ma.simulate(500, misalignment=[0.7, -0.4, 2.5], noise=noise, rng=6)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    expected, _ = Rotation.align_vectors(sim.reference, sim.sensor)
    np.testing.assert_allclose(fit.matrix, expected.as_matrix(), rtol=0, atol=SCIPY_ATOL)


def test_weighted_rotation_model_agrees_with_scipy_align_vectors():
    sim = ma.simulate(300, misalignment=[-1.2, 0.3, 0.1], noise=50.0, rng=7)
    weights = np.random.default_rng(8).uniform(0.1, 3.0, size=300)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model="rotation", weights=weights)
    expected, _ = Rotation.align_vectors(sim.reference, sim.sensor, weights=weights)
    np.testing.assert_allclose(fit.matrix, expected.as_matrix(), rtol=0, atol=SCIPY_ATOL)


def anisotropic_readings(n: int, rng: int) -> np.ndarray:
    """``n`` (a multiple of 8) readings whose second moment is diagonal with distinct entries.

    Each of ``n / 8`` random directions appears with all eight sign patterns, so that the
    cross moments cancel; the axes are then stretched by 3, 2, 1 (times 2e4 nT).
    """
    base = np.random.default_rng(rng).standard_normal((n // 8, 3))
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    signs = np.array(list(itertools.product([1.0, -1.0], repeat=3)))
    return (base[:, None, :] * signs[None]).reshape(-1, 3) * np.array([3.0, 2.0, 1.0]) * 2e4


# A small turn estimated from 400 readings of ~2e4 nT with 1 nT noise is off by ~1e-6 rad.
NOISY_TURN_ATOL = 1e-4


def flipped_z(noise: float, rng: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """(reference, sensor): the sensor's z axis wired the wrong way round, optional noise."""
    sensor = anisotropic_readings(400, rng=rng)
    reference = sensor * np.array([1.0, 1.0, -1.0])
    if noise:
        reference = reference + np.random.default_rng(90).normal(0.0, noise, reference.shape)
    return reference, sensor


def test_rotation_model_never_returns_a_reflection():
    # reference = sensor with its z axis flipped: the best orthogonal map is diag(1, 1, -1), a
    # reflection. The best rotation (max trace(R^T diag(9, 4, -1))) keeps the two strongly
    # excited axes and gives up z: R = I.
    reference, sensor = flipped_z(noise=1.0)
    # No rotation maps an axis onto its opposite: the model does not fit, and says so.
    with pytest.warns(ma.MisfitWarning, match="rotation model does not fit"):
        fit = ma.fit_alignment(reference, sensor, model="rotation")
    assert np.linalg.det(fit.matrix) == pytest.approx(1.0, abs=MATRIX_ATOL)
    np.testing.assert_allclose(fit.matrix.T @ fit.matrix, np.eye(3), rtol=0, atol=MATRIX_ATOL)
    np.testing.assert_allclose(fit.matrix, np.eye(3), rtol=0, atol=NOISY_TURN_ATOL)
    expected, _ = Rotation.align_vectors(reference, sensor)
    np.testing.assert_allclose(fit.matrix, expected.as_matrix(), rtol=0, atol=SCIPY_ATOL)
    # ... while the linear model finds the reflection itself.
    linear = ma.fit_alignment(reference, sensor, model="linear")
    np.testing.assert_allclose(
        linear.matrix, np.diag([1.0, 1.0, -1.0]), rtol=0, atol=NOISY_TURN_ATOL
    )


def random_flipped_z(rng: int) -> tuple[np.ndarray, np.ndarray]:
    directions = np.random.default_rng(rng).standard_normal((400, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    sensor = directions * np.array([3.0, 2.0, 1.0]) * 2e4
    return sensor * np.array([1.0, 1.0, -1.0]), sensor


def test_rotation_model_of_exact_flipped_axis_data_returns_a_usable_fit():
    reference, sensor = random_flipped_z(rng=9)
    # Exact data whose best orthogonal map is a reflection: no noise model fits the residuals.
    with (
        pytest.warns(ma.MisfitWarning, match="rotation model does not fit"),
        pytest.warns(ma.CalibrationWarning, match="residual covariance is singular"),
    ):
        fit = ma.fit_alignment(reference, sensor, model="rotation")
    assert np.linalg.det(fit.matrix) == pytest.approx(1.0, abs=MATRIX_ATOL)
    expected, _ = Rotation.align_vectors(reference, sensor)
    np.testing.assert_allclose(fit.matrix, expected.as_matrix(), rtol=0, atol=SCIPY_ATOL)
    # The residual is of order 1e4 nT: the angles cannot be known to zero error.
    assert fit.residual_rms.max() > 1e3
    assert fit.covariance is None or (np.all(np.isfinite(fit.stderr)) and fit.stderr.min() > 0)


def test_rotation_model_minimises_the_loss_among_rotations():
    sensor = anisotropic_readings(200, rng=10)
    reference = sensor @ (np.diag([1.0, -1.0, 1.0]) @ ma.euler_to_matrix(0.3, 0.2, 0.1)).T
    with (
        pytest.warns(ma.MisfitWarning, match="rotation model does not fit"),
        pytest.warns(ma.CalibrationWarning, match="residual covariance is singular"),
    ):
        fit = ma.fit_alignment(reference, sensor, model="rotation")

    def loss(matrix: np.ndarray) -> float:
        return float(np.sum((reference - sensor @ matrix.T) ** 2))

    best = loss(fit.matrix)
    for candidate in Rotation.random(200, random_state=11).as_matrix():
        assert best <= loss(candidate) * (1.0 + 1e-12)


# --- Reductions: chunks and merges -------------------------------------------------------------


def fit_through_moments(model, method, reference, sensor, weights=None, *, chunk_rows):
    moments = accumulate(
        alignment_moments(model, method), reference, sensor, weights, chunk_rows=chunk_rows
    )
    return solve_alignment(moments, model=model, method=method)


@pytest.mark.parametrize(("model", "method"), MODEL_METHODS)
def test_chunked_reduction_equals_one_chunk(model, method):
    # 215 = 30 * 7 + 5: every chunk, the last one too, has more rows than regressors.
    sim = simulation_for(model, 215, noise=1.0, rng=12)
    whole = ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method)
    one_chunk = fit_through_moments(model, method, sim.reference, sim.sensor, chunk_rows=10_000)
    chunked = fit_through_moments(model, method, sim.reference, sim.sensor, chunk_rows=7)
    assert_same_fit(one_chunk, whole)
    assert_same_fit(chunked, whole)


@pytest.mark.parametrize(("model", "method"), MODEL_METHODS)
def test_weighted_chunked_reduction_equals_one_chunk(model, method):
    sim = simulation_for(model, 215, noise=1.0, rng=13)
    weights = np.random.default_rng(14).uniform(0.5, 2.0, size=215)
    whole = ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method, weights=weights)
    chunked = fit_through_moments(model, method, sim.reference, sim.sensor, weights, chunk_rows=7)
    assert_same_fit(chunked, whole)


# With 0.01 nT noise the residual sum is 1e-4 nT² per row beside terms of 2.5e9 nT²: residuals
# summed about an anchor that does not fit them (one taken from rows that do not determine it)
# would lose ~7 digits when moved to the solution; the reduction moves its anchor instead.
LOW_NOISE_NT = 0.01
# The residual RMS computed directly from the data carries a relative rounding of about
# eps * B / sigma = 1.1e-9 at 0.01 nT noise; allow a factor of 10.
LOW_NOISE_RESIDUAL_RTOL = 1e-8
# After a start whose rows do not fix the solution, the anchor moves once the data determine
# it, and the rows read before keep a rounding of about eps * B² * n_start * |Δ|² in their sum
# of squares (1e-4 relative here). The bound: a tenth of the sampling spread of an RMS
# estimate, 1 / sqrt(2 N), so that the reported noise level is as good as the data allow.
POOR_START_SPREAD_FRACTION = 0.1


def poor_start_rtol(n_rows: int) -> float:
    return POOR_START_SPREAD_FRACTION / np.sqrt(2.0 * n_rows)


def direct_residual_rms(fit: ma.Alignment, sim: ma.Simulation) -> np.ndarray:
    residual = sim.reference - fit.apply(sim.sensor)
    return np.sqrt(np.mean(residual**2, axis=0))


@pytest.mark.parametrize(
    ("model", "remainder"),
    [("linear", 1), ("linear", 2), ("linear", 5), ("affine", 2), ("affine", 3), ("affine", 6)],
)
def test_chunked_residual_is_accurate_with_a_short_last_chunk(model, remainder):
    # A last chunk with fewer rows than regressors cannot fix an anchor of its own.
    sim = simulation_for(model, 14 * 7 + remainder, noise=LOW_NOISE_NT, rng=15)
    chunked = fit_through_moments(model, "lstsq", sim.reference, sim.sensor, chunk_rows=7)
    np.testing.assert_allclose(
        chunked.residual_rms, direct_residual_rms(chunked, sim), rtol=LOW_NOISE_RESIDUAL_RTOL
    )
    whole = ma.fit_alignment(sim.reference, sim.sensor, model=model)
    np.testing.assert_allclose(chunked.matrix, whole.matrix, rtol=0, atol=CHUNKED_MATRIX_ATOL)


def first_chunk_case(case: str):
    """(reference, sensor, weights, chunk_rows) whose first chunk cannot anchor the rest."""
    sim = ma.simulate(200, noise=LOW_NOISE_NT, rng=22)
    reference, sensor, weights = sim.reference, sim.sensor, None
    if case == "zero-weight-first-chunk":  # e.g. the start of a recording flagged as bad
        weights = np.ones(200)
        weights[:7] = 0.0
        chunk_rows = 7
    elif case == "planar-first-chunk":  # the recording starts with a turn about z only
        turn = np.linspace(0.0, np.pi, 20)
        planar = 5e4 * np.stack([np.cos(turn), np.sin(turn), np.zeros_like(turn)], axis=1)
        noise = np.random.default_rng(23).normal(0.0, LOW_NOISE_NT, (2, 20, 3))
        sensor = np.concatenate([planar + noise[0], sensor])
        reference = np.concatenate([planar @ sim.truth.matrix.T + noise[1], reference])
        chunk_rows = 20
    else:  # "chunk-rows-2": every chunk has fewer rows than regressors
        chunk_rows = 2
    return reference, sensor, weights, chunk_rows


@pytest.mark.parametrize("case", ["zero-weight-first-chunk", "planar-first-chunk", "chunk-rows-2"])
def test_chunked_residual_is_accurate_when_the_first_chunk_is_poor(case):
    reference, sensor, weights, chunk_rows = first_chunk_case(case)
    chunked = fit_through_moments(
        "linear", "lstsq", reference, sensor, weights, chunk_rows=chunk_rows
    )
    used = slice(None) if weights is None else weights > 0.0
    residual = reference[used] - chunked.apply(sensor[used])
    np.testing.assert_allclose(
        chunked.residual_rms,
        np.sqrt(np.mean(residual**2, axis=0)),
        rtol=poor_start_rtol(len(residual)),
    )
    whole = ma.fit_alignment(reference, sensor, weights=weights)
    np.testing.assert_allclose(chunked.matrix, whole.matrix, rtol=0, atol=MATRIX_ATOL)


def test_block_residual_is_accurate_after_a_stationary_start():
    """A recording that starts still for longer than one block (a warm-up), then turns."""
    rng = np.random.default_rng(24)
    still = BLOCK_ROWS + 1000
    sim = ma.simulate(3 * BLOCK_ROWS, noise=LOW_NOISE_NT, rng=25)
    field = sim.sensor[0] - rng.normal(0.0, LOW_NOISE_NT, 3)  # one orientation, held
    sensor = np.concatenate([field + rng.normal(0.0, LOW_NOISE_NT, (still, 3)), sim.sensor])
    reference = np.concatenate(
        [field @ sim.truth.matrix.T + rng.normal(0.0, LOW_NOISE_NT, (still, 3)), sim.reference]
    )
    fit = ma.fit_alignment(reference, sensor)
    residual = reference - fit.apply(sensor)
    np.testing.assert_allclose(
        fit.residual_rms, np.sqrt(np.mean(residual**2, axis=0)), rtol=poor_start_rtol(len(sensor))
    )
    direct = np.linalg.lstsq(sensor, reference, rcond=None)[0].T
    np.testing.assert_allclose(fit.matrix, direct, rtol=0, atol=MATRIX_ATOL)


@pytest.mark.parametrize(("model", "method"), MODEL_METHODS)
def test_merging_moments_is_order_independent(model, method):
    sim = simulation_for(model, 240, noise=1.0, rng=16)
    from_chunk = alignment_moments(model, method)
    pieces = [slice(0, 40), slice(40, 115), slice(115, 240)]
    a, b, c = (from_chunk(sim.reference[piece], sim.sensor[piece]) for piece in pieces)
    whole = ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method)
    for merged in [a.merge(b).merge(c), c.merge(a).merge(b), a.merge(b.merge(c)), (b + c) + a]:
        assert_same_fit(solve_alignment(merged, model=model, method=method), whole)


def test_moments_of_different_models_do_not_merge():
    sim = ma.simulate(50, rng=17)
    linear = alignment_moments("linear", "lstsq")(sim.reference, sim.sensor)
    affine = alignment_moments("affine", "lstsq")(sim.reference, sim.sensor)
    quadratic = alignment_moments("linear", "quadratic")(sim.reference, sim.sensor)
    with pytest.raises(ValueError, match="intercept"):
        linear.merge(affine)
    with pytest.raises(ValueError, match="different methods"):
        linear.merge(quadratic)
    with pytest.raises(ValueError, match="not gathered for model='affine'"):
        solve_alignment(linear, model="affine")
    with pytest.raises(ValueError, match="not gathered for model='linear', method='quadratic'"):
        solve_alignment(linear, model="linear", method="quadratic")


# --- Weights -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("model", "method"), MODEL_METHODS)
def test_zero_weights_equal_dropping_those_rows(model, method):
    sim = simulation_for(model, 152, noise=1.0, rng=18)
    reference = sim.reference.copy()
    # Whole chunks of 7 (below) and single rows; the first chunk keeps enough rows to anchor
    # the others (see the xfail above for one that does not).
    dropped = np.zeros(152, dtype=bool)
    dropped[[2, 20, 57, 58, 149]] = True
    dropped[70:84] = True
    reference[dropped] += 1e6  # gross outliers: the fit changes unless they are really ignored
    weights = np.where(dropped, 0.0, 1.0)
    kept = ~dropped
    expected = ma.fit_alignment(reference[kept], sim.sensor[kept], model=model, method=method)
    weighted = ma.fit_alignment(reference, sim.sensor, model=model, method=method, weights=weights)
    assert_same_fit(weighted, expected)
    chunked = fit_through_moments(model, method, reference, sim.sensor, weights, chunk_rows=7)
    assert_same_fit(chunked, expected)


@pytest.mark.parametrize(("model", "method"), MODEL_METHODS)
def test_integer_weight_two_equals_duplicating_a_row(model, method):
    sim = simulation_for(model, 120, noise=5.0, rng=19)
    rows = [3, 50, 51, 119]
    weights = np.ones(120)
    weights[rows] = 2.0
    weighted = ma.fit_alignment(
        sim.reference, sim.sensor, model=model, method=method, weights=weights
    )
    duplicated = ma.fit_alignment(
        np.concatenate([sim.reference, sim.reference[rows]]),
        np.concatenate([sim.sensor, sim.sensor[rows]]),
        model=model,
        method=method,
    )
    np.testing.assert_allclose(weighted.matrix, duplicated.matrix, rtol=0, atol=MATRIX_ATOL)
    np.testing.assert_allclose(weighted.offset, duplicated.offset, rtol=0, atol=OFFSET_ATOL_NT)
    np.testing.assert_allclose(weighted.residual_rms, duplicated.residual_rms, rtol=DERIVED_RTOL)
    # The fit must have used the weights: unweighted, the estimate differs at this noise (by
    # ~ (5 nT / 5e4 nT) / sqrt(120) * 4 / 120 ~ 3e-7, far above rounding).
    unweighted = ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method)
    assert np.abs(unweighted.matrix - weighted.matrix).max() > 1e3 * MATRIX_ATOL
    # Weights are relative inverse variances, not frequencies: the weighted fit used 120
    # samples, the duplicated one 124 (documented on Alignment.n_samples).
    assert weighted.n_samples == 120
    assert duplicated.n_samples == 124


@pytest.mark.parametrize(("model", "method"), MODEL_METHODS)
def test_scaling_all_weights_changes_nothing(model, method):
    sim = simulation_for(model, 100, noise=1.0, rng=20)
    weights = np.random.default_rng(21).uniform(0.2, 1.0, size=100)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method, weights=weights)
    scaled = ma.fit_alignment(
        sim.reference, sim.sensor, model=model, method=method, weights=weights * 1234.5
    )
    assert_same_fit(scaled, fit)
