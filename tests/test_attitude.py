"""Attitudes as references (magalign.attitude) and the IGRF's field vector (magalign.geomagnetic).

The rotation matrices are checked against scipy's Rotation for every convention, the two world
frames against each other, the body's rates against a simulated IMU's exact ones with the
error the finite step allows.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magalign.attitude import (
    ATTITUDE_CONVENTIONS,
    body_rates,
    field_in_body,
    rotation_matrices,
    world_vector,
)
from magalign.imu_simulation import simulate_imu
from magalign.rotation import euler_to_matrix

ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def random_rotations(count: int, seed: int) -> Rotation:
    return Rotation.random(count, random_state=seed)


def test_the_four_conventions_are_listed():
    assert ATTITUDE_CONVENTIONS == ("wxyz", "xyzw", "rpy-deg", "rpy-rad")


def test_quaternions_in_either_order_give_scipys_matrices():
    rotations = random_rotations(50, 1)
    scalar_last = rotations.as_quat()
    scale = np.random.default_rng(2).uniform(0.5, 3.0, size=(50, 1))  # any norm, any sign
    expected = rotations.as_matrix()
    np.testing.assert_allclose(rotation_matrices(scalar_last * scale, "xyzw"), expected, atol=1e-12)
    np.testing.assert_allclose(
        rotation_matrices(-scale * scalar_last[:, [3, 0, 1, 2]], "wxyz"), expected, atol=1e-12
    )


@pytest.mark.parametrize("convention", ["rpy-deg", "rpy-rad"])
def test_euler_angles_are_the_aerospace_z_y_x(convention):
    rotations = random_rotations(50, 3)
    # scipy's intrinsic "ZYX" is Rz(yaw) Ry(pitch) Rx(roll), body to world.
    yaw, pitch, roll = rotations.as_euler("ZYX", degrees=convention == "rpy-deg").T
    attitude = np.column_stack([roll, pitch, yaw])
    matrices = rotation_matrices(attitude, convention)
    np.testing.assert_allclose(matrices, rotations.as_matrix(), atol=1e-12)
    degrees = convention == "rpy-deg"
    np.testing.assert_allclose(
        matrices, euler_to_matrix(yaw, pitch, roll, degrees=degrees), atol=1e-12
    )


def test_a_pure_yaw_turns_the_body_x_axis_towards_the_world_y():
    matrices = rotation_matrices([[0.0, 0.0, 90.0]], "rpy-deg")
    np.testing.assert_allclose(matrices[0] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_the_field_in_the_body_is_the_same_in_both_world_frames():
    rotations = random_rotations(20, 4)
    field = np.array([1500.0, 19_000.0, -46_000.0])
    enu = field_in_body(rotations.as_quat(), field, convention="xyzw", frame="ENU")
    # The same body attitude, now into north-east-down.
    ned_attitude = (Rotation.from_matrix(ENU_TO_NED) * rotations).as_quat()
    ned = field_in_body(ned_attitude, field, convention="xyzw", frame="NED")
    np.testing.assert_allclose(ned, enu, atol=1e-8)
    np.testing.assert_allclose(enu, rotations.apply(field, inverse=True), atol=1e-8)
    np.testing.assert_allclose(world_vector(field, "NED"), [19_000.0, 1500.0, 46_000.0])


@pytest.mark.parametrize(
    ("shape", "convention"),
    [((5, 3), "wxyz"), ((5, 4), "rpy-deg"), ((5,), "xyzw"), ((5, 3, 1), "rpy-rad")],
)
def test_a_wrong_shape_is_refused_naming_the_shape(shape, convention):
    with pytest.raises(ValueError, match=r"shape \(N, [34]\)"):
        rotation_matrices(np.ones(shape), convention)


def test_an_unknown_convention_lists_the_known_ones():
    with pytest.raises(ValueError, match="rpy-deg"):
        rotation_matrices(np.ones((2, 4)), "zyx")


def test_a_zero_quaternion_is_refused_and_a_nan_row_is_nan():
    with pytest.raises(ValueError, match="row 1 has zero norm"):
        rotation_matrices([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    matrices = rotation_matrices([[1.0, 0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 0.0]])
    assert np.all(np.isfinite(matrices[0]))
    assert np.all(np.isnan(matrices[1]))
    angles = rotation_matrices([[0.0, 0.0, 0.0], [np.nan, 1.0, 2.0]], "rpy-rad")
    assert np.all(np.isfinite(angles[0]))
    assert np.all(np.isnan(angles[1]))


def _rate_error_bound(sim, step):
    """The finite-step error of body_rates at interior samples (second order in the step).

    Each interval's rotation vector over its length is the mean rate over it plus Magnus's
    second term, at most h²|ω||ω̇|/12; the mean over an interval is the midpoint's value plus
    h²ω̈/24, and the average of the two intervals about a sample its value plus h²ω̈/8.
    """
    rate = sim.angular_rate
    first = np.gradient(rate, step, axis=0)
    second = np.gradient(first, step, axis=0)
    speed = np.linalg.norm(rate, axis=1).max()
    return step**2 * (np.abs(second).max() * (1 / 8 + 1 / 24) + speed * np.abs(first).max() / 12)


@pytest.mark.parametrize("convention", ["wxyz", "rpy-rad"])
def test_body_rates_match_the_simulated_rates_within_the_steps_error(convention):
    errors = []
    for n, rate_hz in ((1000, 50.0), (2000, 100.0)):
        sim = simulate_imu(n, rate_hz=rate_hz, rate_rms=1.5, rng=5)  # the same motion
        attitude = sim.attitude
        if convention == "rpy-rad":
            yaw, pitch, roll = Rotation.from_quat(attitude[:, [1, 2, 3, 0]]).as_euler("ZYX").T
            attitude = np.column_stack([roll, pitch, yaw])
        rates = body_rates(attitude, sim.time, convention=convention)
        error = np.abs(rates - sim.angular_rate)[1:-1].max()
        assert error <= _rate_error_bound(sim, 1.0 / rate_hz)
        errors.append(error)
    # Second order: halving the step quarters the error.
    assert 3.0 < errors[0] / errors[1] < 5.0


def test_body_rates_refuse_times_that_do_not_increase():
    with pytest.raises(ValueError, match="increase"):
        body_rates(np.tile([1.0, 0.0, 0.0, 0.0], (3, 1)), [0.0, 0.1, 0.1])


# --- The IGRF's field vector ----------------------------------------------------------------


def test_the_igrf_vector_has_the_igrf_magnitude_and_dips_north():
    pytest.importorskip("ppigrf")
    from magalign.geomagnetic import field_magnitude, field_vector

    # Berlin: the field dips about 68° below the horizon and points a few degrees east.
    east, north, up = field_vector(52.5, 13.4, 50.0, "2020-06-01")
    assert np.hypot(np.hypot(east, north), up) == pytest.approx(
        field_magnitude(52.5, 13.4, 50.0, "2020-06-01"), rel=1e-12
    )
    dip = np.degrees(np.arctan2(-up, np.hypot(east, north)))
    assert 60.0 < dip < 75.0
    assert 0.0 < np.degrees(np.arctan2(east, north)) < 10.0
    # Southern hemisphere: the field points up out of the ground.
    assert field_vector(-35.0, 149.0, 0.0, "2020-06-01")[2] > 0.0


def test_the_igrf_vector_refuses_what_field_magnitude_refuses():
    pytest.importorskip("ppigrf")
    from magalign.geomagnetic import field_vector

    with pytest.raises(ValueError, match="latitude"):
        field_vector(95.0, 0.0, 0.0, "2020-01-01")
    with pytest.raises(ValueError, match="YYYY-MM-DD"):
        field_vector(10.0, 0.0, 0.0, "1 May 2020")
    with pytest.raises(ValueError, match="IGRF model holds dates"):
        field_vector(10.0, 0.0, 0.0, "1850-01-01")
