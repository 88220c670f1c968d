"""Rotation parameterisation (the paper's Eq. 1): pinned against scipy, round trips, projection."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import magalign as ma

# Each element of Rz Ry Rx is a sum of at most two products of three sines/cosines, all O(1):
# a few units of float64 rounding (2.2e-16) each.
ELEMENT_ATOL = 1e-14
# Away from gimbal lock (cos beta >= MIN_COS_BETA) the angle formulas lose a factor 1/cos(beta)
# of accuracy: 2.2e-16 / 1e-3 = 2e-13 rad, so 1e-11 leaves a margin of 50.
MIN_COS_BETA = 1e-3
ANGLE_ATOL = 1e-11
# Reconstructing a matrix from angles computed at cos(beta) >= MIN_COS_BETA: same budget.
MATRIX_ROUNDTRIP_ATOL = 1e-11
# The SVD of a 3x3 matrix with entries up to 10 is backward stable to ~10 * 2.2e-16 per entry;
# orthogonality and determinant of the result hold to a few times that.
ORTHOGONALITY_ATOL = 1e-12
# Near (not at) gimbal lock the documented trade-off of matrix_to_euler (GIMBAL_LOCK_COS_BETA =
# 1e-9) bounds the angle error by about 1e-7 rad (eps / cos beta just above the threshold, or the
# dropped cos beta below it): a matrix error of a few 1e-7 at worst.
NEAR_LOCK_MATRIX_ATOL = 1e-6

angles = st.floats(min_value=-2 * np.pi, max_value=2 * np.pi, allow_nan=False)
principal_angles = st.floats(min_value=-np.pi, max_value=np.pi, allow_nan=False)
quaternions = st.lists(
    st.floats(min_value=-1.0, max_value=1.0, allow_nan=False), min_size=4, max_size=4
).filter(lambda q: np.linalg.norm(q) > 0.1)
matrices = st.lists(
    st.floats(min_value=-10.0, max_value=10.0, allow_nan=False), min_size=9, max_size=9
).map(lambda values: np.array(values).reshape(3, 3))


def wrap(angle):
    """Angle difference folded into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def rotation_from_quaternion(q) -> np.ndarray:
    return Rotation.from_quat(np.asarray(q, dtype=float)).as_matrix()


# --- The product form of Eq. 1 --------------------------------------------------------------


@given(angles, angles, angles)
def test_euler_to_matrix_matches_scipy_intrinsic_zyx(alpha, beta, gamma):
    expected = Rotation.from_euler("ZYX", [alpha, beta, gamma]).as_matrix()
    actual = ma.euler_to_matrix(alpha, beta, gamma)
    assert actual.shape == (3, 3)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=ELEMENT_ATOL)


def test_euler_to_matrix_vectorised_matches_scipy():
    rng = np.random.default_rng(11)
    a, b, g = rng.uniform(-np.pi, np.pi, size=(3, 40))
    actual = ma.euler_to_matrix(a, b, g)
    assert actual.shape == (40, 3, 3)
    expected = Rotation.from_euler("ZYX", np.stack([a, b, g], axis=1)).as_matrix()
    np.testing.assert_allclose(actual, expected, rtol=0, atol=ELEMENT_ATOL)


def test_euler_to_matrix_broadcasts_scalar_against_vector():
    beta = np.linspace(-1.0, 1.0, 7)
    actual = ma.euler_to_matrix(0.3, beta, -0.2)
    assert actual.shape == (7, 3, 3)
    for index, b in enumerate(beta):
        np.testing.assert_allclose(
            actual[index], ma.euler_to_matrix(0.3, b, -0.2), rtol=0, atol=ELEMENT_ATOL
        )


def test_product_order_is_rz_ry_rx_not_the_reverse():
    # The extrinsic order (Rx Ry Rz) is a different matrix for generic angles: the pin above
    # could not pass by accident.
    alpha, beta, gamma = 0.4, -0.3, 0.7
    h = ma.euler_to_matrix(alpha, beta, gamma)
    reverse = Rotation.from_euler("zyx", [alpha, beta, gamma]).as_matrix()
    assert np.abs(h - reverse).max() > 0.1


@pytest.mark.parametrize(
    ("alpha", "beta", "gamma", "vector", "image"),
    [
        (90.0, 0.0, 0.0, [1, 0, 0], [0, 1, 0]),  # Rz(90°): x -> y
        (0.0, 90.0, 0.0, [0, 0, 1], [1, 0, 0]),  # Ry(90°): z -> x
        (0.0, 0.0, 90.0, [0, 1, 0], [0, 0, 1]),  # Rx(90°): y -> z
        (90.0, 0.0, 90.0, [0, 1, 0], [0, 0, 1]),  # Rx first, then Rz leaves z alone
        (90.0, 90.0, 0.0, [0, 0, 1], [0, 1, 0]),  # z -Ry-> x -Rz-> y
    ],
)
def test_elementary_turns_in_degrees(alpha, beta, gamma, vector, image):
    h = ma.euler_to_matrix(alpha, beta, gamma, degrees=True)
    np.testing.assert_allclose(h @ vector, image, rtol=0, atol=ELEMENT_ATOL)


@given(angles, angles, angles)
def test_degrees_flag_is_a_unit_conversion(alpha, beta, gamma):
    in_degrees = ma.euler_to_matrix(
        np.rad2deg(alpha), np.rad2deg(beta), np.rad2deg(gamma), degrees=True
    )
    np.testing.assert_allclose(
        in_degrees, ma.euler_to_matrix(alpha, beta, gamma), rtol=0, atol=ELEMENT_ATOL
    )
    h = ma.euler_to_matrix(alpha, beta, gamma)
    np.testing.assert_allclose(
        ma.matrix_to_euler(h, degrees=True),
        np.rad2deg(ma.matrix_to_euler(h)),
        rtol=0,
        atol=np.rad2deg(ANGLE_ATOL),
    )


# --- Eq. 3 and its misprint -------------------------------------------------------------------


def printed_eq3(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """The seed paper's expanded matrix (Eq. 3) exactly as printed, (3, 1) = -sin(alpha)."""
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    cg, sg = np.cos(gamma), np.sin(gamma)
    return np.array(
        [
            [ca * cb, -sa * cg + ca * sb * sg, sa * sg + ca * sb * cg],
            [sa * cb, ca * cg + sa * sb * sg, -ca * sg + sa * sb * cg],
            [-sa, cb * sg, cb * cg],
        ]
    )


@given(angles, angles, angles)
def test_element_31_is_minus_sin_beta(alpha, beta, gamma):
    h = ma.euler_to_matrix(alpha, beta, gamma)
    np.testing.assert_allclose(h[2, 0], -np.sin(beta), rtol=0, atol=ELEMENT_ATOL)


def test_printed_eq3_misprint_differs_only_in_element_31():
    alpha, beta, gamma = 0.3, -0.2, 0.5
    h = ma.euler_to_matrix(alpha, beta, gamma)
    printed = printed_eq3(alpha, beta, gamma)
    difference = np.abs(h - printed)
    difference_31 = difference[2, 0]
    difference[2, 0] = 0.0
    np.testing.assert_allclose(difference, 0.0, rtol=0, atol=ELEMENT_ATOL)
    # -sin(beta) = 0.199 against the printed -sin(alpha) = -0.296.
    assert difference_31 == pytest.approx(abs(np.sin(alpha) - np.sin(beta)), abs=ELEMENT_ATOL)
    assert difference_31 > 0.4
    # The printed matrix is not even a rotation; the product is.
    assert np.abs(printed.T @ printed - np.eye(3)).max() > 0.01
    np.testing.assert_allclose(h.T @ h, np.eye(3), rtol=0, atol=ELEMENT_ATOL)


# --- Round trips ------------------------------------------------------------------------------


@given(
    principal_angles,
    st.floats(min_value=-np.pi / 2, max_value=np.pi / 2, allow_nan=False),
    principal_angles,
)
def test_angles_matrix_angles_round_trip_away_from_gimbal_lock(alpha, beta, gamma):
    assume(np.cos(beta) >= MIN_COS_BETA)
    recovered = ma.matrix_to_euler(ma.euler_to_matrix(alpha, beta, gamma))
    assert recovered.shape == (3,)
    # alpha and gamma are defined modulo 2 pi (alpha = -pi may come back as +pi).
    np.testing.assert_allclose(wrap(recovered - [alpha, beta, gamma]), 0.0, rtol=0, atol=ANGLE_ATOL)


@given(quaternions)
def test_matrix_angles_matrix_round_trip_for_any_rotation(q):
    rotation = rotation_from_quaternion(q)
    assume(np.hypot(rotation[0, 0], rotation[1, 0]) >= MIN_COS_BETA)
    recovered = ma.matrix_to_euler(rotation)
    alpha, beta, gamma = recovered
    assert -np.pi <= alpha <= np.pi
    assert -np.pi / 2 <= beta <= np.pi / 2
    assert -np.pi <= gamma <= np.pi
    np.testing.assert_allclose(
        ma.euler_to_matrix(*recovered), rotation, rtol=0, atol=MATRIX_ROUNDTRIP_ATOL
    )


def exactly_locked(alpha: float, sign: float, gamma: float) -> np.ndarray:
    """Rz(alpha) Ry(sign * 90°) Rx(gamma) with cos(beta) exactly 0 (no rounding of pi/2)."""
    rz = np.array(
        [[np.cos(alpha), -np.sin(alpha), 0], [np.sin(alpha), np.cos(alpha), 0], [0, 0, 1]]
    )
    ry = np.array([[0.0, 0.0, sign], [0.0, 1.0, 0.0], [-sign, 0.0, 0.0]])
    rx = np.array(
        [[1, 0, 0], [0, np.cos(gamma), -np.sin(gamma)], [0, np.sin(gamma), np.cos(gamma)]]
    )
    return rz @ ry @ rx


@given(principal_angles, st.sampled_from([1.0, -1.0]), principal_angles, st.booleans())
def test_round_trip_at_gimbal_lock_sets_gamma_to_zero(alpha, sign, gamma, exact_zero):
    if exact_zero:
        rotation = exactly_locked(alpha, sign, gamma)
    else:  # pi/2 in float64: cos(beta) = 6e-17
        rotation = ma.euler_to_matrix(alpha, sign * np.pi / 2, gamma)
    recovered = ma.matrix_to_euler(rotation)
    assert recovered[2] == 0.0
    assert recovered[1] == pytest.approx(sign * np.pi / 2, abs=ELEMENT_ATOL)
    # Only alpha - gamma (beta = +90°) or alpha + gamma (beta = -90°) is determined.
    np.testing.assert_allclose(
        wrap(recovered[0] - (alpha - sign * gamma)), 0.0, rtol=0, atol=ANGLE_ATOL
    )
    np.testing.assert_allclose(
        ma.euler_to_matrix(*recovered), rotation, rtol=0, atol=MATRIX_ROUNDTRIP_ATOL
    )


@pytest.mark.parametrize("distance", [1e-12, 5e-10, 1e-9, 2e-9, 1e-8, 1e-7, 1e-6])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_round_trip_near_gimbal_lock_stays_within_documented_accuracy(distance, sign):
    rng = np.random.default_rng(5)
    for alpha, gamma in rng.uniform(-np.pi, np.pi, size=(50, 2)):
        rotation = Rotation.from_euler("ZYX", [alpha, sign * (np.pi / 2 - distance), gamma])
        matrix = rotation.as_matrix()
        recovered = ma.matrix_to_euler(matrix)
        np.testing.assert_allclose(
            ma.euler_to_matrix(*recovered), matrix, rtol=0, atol=NEAR_LOCK_MATRIX_ATOL
        )


def test_matrix_to_euler_vectorised_matches_one_by_one():
    rng = np.random.default_rng(3)
    stack = Rotation.random(25, random_state=rng).as_matrix()
    stack[0] = exactly_locked(0.4, 1.0, -0.3)
    stack[1] = exactly_locked(-2.0, -1.0, 1.0)
    actual = ma.matrix_to_euler(stack)
    assert actual.shape == (25, 3)
    for index, matrix in enumerate(stack):
        np.testing.assert_allclose(actual[index], ma.matrix_to_euler(matrix), rtol=0, atol=0)
    np.testing.assert_allclose(ma.euler_to_matrix(*actual.T), stack, rtol=0, atol=ELEMENT_ATOL)


# --- Projection onto SO(3) --------------------------------------------------------------------


def test_matrix_to_euler_projects_table1_onto_the_polar_factor(table1):
    # det(Table 1) > 0, so its orthogonal polar factor is the nearest rotation.
    assert np.linalg.det(table1) > 0.0
    polar_factor, _ = scipy.linalg.polar(table1)
    np.testing.assert_allclose(
        ma.nearest_rotation(table1), polar_factor, rtol=0, atol=ORTHOGONALITY_ATOL
    )
    angles_of_table1 = ma.matrix_to_euler(table1)
    np.testing.assert_allclose(
        ma.euler_to_matrix(*angles_of_table1), polar_factor, rtol=0, atol=ORTHOGONALITY_ATOL
    )
    expected = Rotation.from_matrix(polar_factor).as_euler("ZYX")
    np.testing.assert_allclose(angles_of_table1, expected, rtol=0, atol=ANGLE_ATOL)
    # The projection changed the matrix: the angles are not those of a naive reading of Table 1.
    assert np.abs(polar_factor - table1).max() > 0.1


def assert_proper_rotation(matrix: np.ndarray) -> None:
    np.testing.assert_allclose(matrix.T @ matrix, np.eye(3), rtol=0, atol=ORTHOGONALITY_ATOL)
    assert np.linalg.det(matrix) == pytest.approx(1.0, abs=ORTHOGONALITY_ATOL)


@pytest.mark.parametrize(
    "matrix",
    [
        np.diag([1.0, 1.0, -1.0]) @ np.array(ma.TABLE1_MATRIX),
        -np.array(ma.TABLE1_MATRIX),
        -np.eye(3),
        np.diag([1.0, -1.0, 1.0]),
        np.zeros((3, 3)),
        np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]),  # singular
    ],
    ids=["flipped-table1", "minus-table1", "minus-identity", "reflection", "zero", "singular"],
)
def test_nearest_rotation_is_never_a_reflection(matrix):
    assert_proper_rotation(ma.nearest_rotation(matrix))


def test_nearest_rotation_of_negative_determinant_known_answer():
    # max over SO(3) of trace(R^T diag(3, 2, -1)) = 3 R11 + 2 R22 - R33 is 4, at R = I; the
    # nearest orthogonal matrix, diag(1, 1, -1), is a reflection and must not be returned.
    np.testing.assert_allclose(
        ma.nearest_rotation(np.diag([3.0, 2.0, -1.0])), np.eye(3), rtol=0, atol=ORTHOGONALITY_ATOL
    )


def test_nearest_rotation_vectorised_mixes_signs_of_determinant(table1):
    stack = np.stack([table1, -table1, np.diag([3.0, 2.0, -1.0]), np.eye(3)])
    result = ma.nearest_rotation(stack)
    assert result.shape == (4, 3, 3)
    for index, matrix in enumerate(stack):
        assert_proper_rotation(result[index])
        np.testing.assert_allclose(
            result[index], ma.nearest_rotation(matrix), rtol=0, atol=ORTHOGONALITY_ATOL
        )


@given(matrices, quaternions)
def test_nearest_rotation_is_a_rotation_no_farther_than_any_other(matrix, q):
    nearest = ma.nearest_rotation(matrix)
    assert_proper_rotation(nearest)
    other = rotation_from_quaternion(q)
    scale = max(1.0, np.abs(matrix).max())
    assert np.linalg.norm(nearest - matrix) <= np.linalg.norm(other - matrix) + (
        ORTHOGONALITY_ATOL * scale
    )


@given(quaternions)
def test_nearest_rotation_leaves_a_rotation_unchanged(q):
    rotation = rotation_from_quaternion(q)
    np.testing.assert_allclose(
        ma.nearest_rotation(rotation), rotation, rtol=0, atol=ORTHOGONALITY_ATOL
    )


def test_rotation_functions_do_not_modify_their_input(table1):
    original = table1.copy()
    ma.nearest_rotation(table1)
    ma.matrix_to_euler(table1)
    np.testing.assert_array_equal(table1, original)


def test_skews_are_skew_of_each_row():
    from magalign.rotation import skew, skews

    vectors = np.random.default_rng(3).normal(size=(7, 3))
    others = np.random.default_rng(4).normal(size=(7, 3))
    matrices = skews(vectors)
    assert matrices.shape == (7, 3, 3)
    for vector, matrix, other in zip(vectors, matrices, others, strict=True):
        assert np.array_equal(matrix, skew(vector))
        assert np.allclose(matrix @ other, np.cross(vector, other))
