"""The firmwares' lists of rotations against independent constructions of each matrix."""

from __future__ import annotations

import math

import numpy as np
import pytest

from magalign.autopilots.rotations import (
    CUSTOM,
    firmware_matrix,
    listed_rotation,
    listed_rotations,
    nearest_listed,
    rotation_angle,
)
from magalign.rotation import euler_to_matrix

# Matrices built from exact constants agree to rounding of a few float64 ulps.
EXACT = 1e-12
# ArduPilot's code 38 is written out to 32 digits; the angles of its header give it to the
# rounding of float64 trigonometry.
HEADER_ANGLES = 1e-9
# PX4's code 38 (whole degrees 90, 68, 293) against ArduPilot's (90, 68.8, 293.3): the angle
# between them, computed once by hand from the two Euler triples, is 0.85 degrees.
CODE_38_GAP = (0.5, 1.2)

H = 0.70710678118654757  # HALF_SQRT_2 of libraries/AP_Math/vector3.cpp


def _ardupilot_rotate(code: int, v: np.ndarray) -> np.ndarray:
    """Vector3<T>::rotate of libraries/AP_Math/vector3.cpp, case by case, transcribed."""
    x, y, z = (float(c) for c in v)
    if code == 1:  # ROTATION_YAW_45
        tmp = H * (x - y)
        y = H * (x + y)
        x = tmp
    elif code == 3:  # ROTATION_YAW_135
        tmp = -H * (x + y)
        y = H * (x - y)
        x = tmp
    elif code == 9:  # ROTATION_ROLL_180_YAW_45
        tmp = H * (x + y)
        y = H * (x - y)
        x = tmp
        z = -z
    elif code == 10:  # ROTATION_ROLL_180_YAW_90
        x, y, z = y, x, -z
    elif code == 19:  # ROTATION_ROLL_90_YAW_135
        tmp = z
        z = y
        y = -tmp
        tmp = -H * (x + y)
        y = H * (x - y)
        x = tmp
    elif code == 26:  # ROTATION_PITCH_180_YAW_90
        z = -z
        tmp = -x
        x = -y
        y = tmp
    elif code == 27:  # ROTATION_PITCH_180_YAW_270
        x = -x
        z = -z
        tmp = x
        x = y
        y = -tmp
    elif code == 28:  # ROTATION_ROLL_90_PITCH_90
        tmp = z
        z = y
        y = -tmp
        tmp = z
        z = -x
        x = tmp
    elif code == 31:  # ROTATION_ROLL_90_PITCH_180
        tmp = z
        z = y
        y = -tmp
        x = -x
        z = -z
    elif code == 35:  # ROTATION_ROLL_270_PITCH_270
        tmp = z
        z = -y
        y = tmp
        tmp = z
        z = x
        x = -tmp
    elif code == 36:  # ROTATION_ROLL_90_PITCH_180_YAW_90
        tmp = z
        z = y
        y = -tmp
        x = -x
        z = -z
        tmp = x
        x = -y
        y = tmp
    elif code == 37:  # ROTATION_ROLL_90_YAW_270
        tmp = z
        z = y
        y = -tmp
        tmp = x
        x = y
        y = -tmp
    elif code == 38:  # ROTATION_ROLL_90_PITCH_68_YAW_293
        x, y, z = (
            0.14303897231223747232853327204793 * x
            + 0.36877648650320382639478111741482 * y
            + -0.91844638134308709265241077446262 * z,
            -0.33213277779664740485543461545603 * x
            + -0.85628942146641884303193137384369 * y
            + -0.39554550256296522325882847326284 * z,
            -0.93232380121551217122544130688766 * x
            + 0.36162457008209242248497616856184 * y
            + 0.00000000000000002214311861220361 * z,
        )
    elif code == 40:  # ROTATION_ROLL_90_PITCH_315
        tmp = z
        z = y
        y = -tmp
        tmp = H * (x - z)
        z = H * (x + z)
        x = tmp
    elif code == 41:  # ROTATION_PITCH_7
        sin_pitch = 0.1218693434051474899781908334262
        cos_pitch = 0.99254615164132198312785249072476
        x, z = cos_pitch * x + sin_pitch * z, -sin_pitch * x + cos_pitch * z
    elif code == 42:  # ROTATION_ROLL_45
        tmp = H * (y - z)
        z = H * (y + z)
        y = tmp
    elif code == 43:  # ROTATION_ROLL_315
        tmp = H * (y + z)
        z = H * (z - y)
        y = tmp
    else:
        raise AssertionError(f"case {code} not transcribed")
    return np.array([x, y, z])


ARDUPILOT_TRANSCRIBED = (1, 3, 9, 10, 19, 26, 27, 28, 31, 35, 36, 37, 38, 40, 41, 42, 43)


def _px4_rotate(name: str, v: np.ndarray) -> np.ndarray:
    """rotate_3f of PX4 src/lib/conversion/rotation.cpp, by the enum's name, transcribed.

    Its old explicit case for ROTATION_PITCH_90_YAW_180, (z, -y, x), is not transcribed: it is
    the rotation of ROTATION_ROLL_180_PITCH_270, not that of the table's (0, 90, 180), which
    get_rot_matrix (what Magnetometer::set_rotation uses) builds.
    """
    x, y, z = (float(c) for c in v)
    s = 0.70710678118654752  # M_SQRT1_2_F
    if name == "ROTATION_ROLL_90_YAW_90":
        return np.array([z, x, y])
    if name == "ROTATION_ROLL_180_PITCH_270":
        return np.array([z, -y, x])
    if name == "ROTATION_ROLL_90_YAW_270":
        return np.array([-z, -x, y])
    if name == "ROTATION_ROLL_270_YAW_180":
        return np.array([-x, -z, -y])
    if name == "ROTATION_ROLL_270_YAW_270":
        tmp = z
        z = -y
        y = tmp
        tmp = x
        x = y
        y = -tmp
        return np.array([x, y, z])
    if name == "ROTATION_PITCH_45":
        return np.array([s * x + s * z, y, s * z - s * x])
    if name == "ROTATION_PITCH_315":
        return np.array([s * x - s * z, y, s * z + s * x])
    raise AssertionError(f"case {name} not transcribed")


PX4_TRANSCRIBED = (
    "ROTATION_ROLL_90_YAW_90",
    "ROTATION_ROLL_180_PITCH_270",
    "ROTATION_ROLL_90_YAW_270",
    "ROTATION_ROLL_270_YAW_180",
    "ROTATION_ROLL_270_YAW_270",
    "ROTATION_PITCH_45",
    "ROTATION_PITCH_315",
)


@pytest.mark.parametrize("code", ARDUPILOT_TRANSCRIBED)
def test_ardupilot_matrix_rotates_as_vector3_rotate(code: int) -> None:
    rng = np.random.default_rng(code)
    matrix = listed_rotation("ardupilot", code).matrix
    for v in rng.normal(size=(5, 3)):
        np.testing.assert_allclose(matrix @ v, _ardupilot_rotate(code, v), atol=EXACT)


@pytest.mark.parametrize("name", PX4_TRANSCRIBED)
def test_px4_matrix_rotates_as_rotate_3f(name: str) -> None:
    rng = np.random.default_rng(len(name))
    (listed,) = [r for r in listed_rotations("px4") if r.name == name]
    for v in rng.normal(size=(5, 3)):
        np.testing.assert_allclose(listed.matrix @ v, _px4_rotate(name, v), atol=EXACT)


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_every_listed_matrix_is_the_scipy_euler_product(firmware: str) -> None:
    transform = pytest.importorskip("scipy.spatial.transform")
    for listed in listed_rotations(firmware):
        expected = transform.Rotation.from_euler(
            "xyz", [listed.roll, listed.pitch, listed.yaw], degrees=True
        ).as_matrix()
        tolerance = HEADER_ANGLES if (firmware, listed.code) == ("ardupilot", 38) else EXACT
        np.testing.assert_allclose(listed.matrix, expected, atol=tolerance, err_msg=listed.name)
        np.testing.assert_allclose(listed.matrix @ listed.matrix.T, np.eye(3), atol=EXACT)
        assert np.linalg.det(listed.matrix) == pytest.approx(1.0, abs=EXACT)


def test_lists_have_the_sources_codes_and_names() -> None:
    ardupilot = listed_rotations("ardupilot")
    px4 = listed_rotations("px4")
    assert [r.code for r in ardupilot] == list(range(44))
    assert [r.code for r in px4] == list(range(48))
    assert ardupilot[41].name == "ROTATION_PITCH_7"
    assert px4[41].name == "ROTATION_ROLL_270_YAW_180"
    assert px4[47].name == "ROTATION_ROLL_270_YAW_315"
    for listed in (*ardupilot, *px4):
        assert listed.name.startswith("ROTATION_")


def test_shared_codes_agree_where_the_sources_say_they_do() -> None:
    ardupilot = {r.code: r for r in listed_rotations("ardupilot")}
    for px4 in listed_rotations("px4"):
        if px4.code in (*range(38), 39, 40):
            assert px4.name == ardupilot[px4.code].name
            np.testing.assert_array_equal(px4.matrix, ardupilot[px4.code].matrix)
    gap = rotation_angle(
        listed_rotation("px4", 38).matrix @ listed_rotation("ardupilot", 38).matrix.T
    )
    assert CODE_38_GAP[0] < gap < CODE_38_GAP[1]
    assert listed_rotation("px4", 41).name != listed_rotation("ardupilot", 41).name


def test_firmware_matrix_is_magaligns_zyx_product() -> None:
    rng = np.random.default_rng(3)
    for roll, pitch, yaw in rng.uniform(-180, 180, size=(20, 3)):
        np.testing.assert_allclose(
            firmware_matrix(roll, pitch, yaw),
            euler_to_matrix(yaw, pitch, roll, degrees=True),
            atol=EXACT,
        )
    np.testing.assert_allclose(
        firmware_matrix(math.pi / 2, 0, 0, degrees=False), firmware_matrix(90, 0, 0), atol=EXACT
    )


def test_unknown_code_names_the_valid_ones() -> None:
    with pytest.raises(ValueError, match=r"0-43.*101, 102"):
        listed_rotation("ardupilot", 44)
    with pytest.raises(ValueError, match=r"0-47"):
        listed_rotation("px4", -1)
    with pytest.raises(ValueError, match="firmware"):
        listed_rotations("betaflight")


def test_nearest_listed_returns_the_rest_on_the_left() -> None:
    rng = np.random.default_rng(7)
    for firmware in ("ardupilot", "px4"):
        for listed in listed_rotations(firmware)[::5]:
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            angle = rng.uniform(1.0, 10.0)
            rest = firmware_matrix(0, 0, 0)
            skew = np.array(
                [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]
            )
            theta = math.radians(angle)
            rest = np.eye(3) + math.sin(theta) * skew + (1 - math.cos(theta)) * skew @ skew
            found, remainder = nearest_listed(firmware, rest @ listed.matrix)
            np.testing.assert_allclose(found.matrix, listed.matrix, atol=EXACT)
            assert remainder == pytest.approx(angle, abs=1e-9)


def test_a_minus_30_degree_mount_snaps_15_degrees_away() -> None:
    found, remainder = nearest_listed("px4", firmware_matrix(0, 0, -30))
    assert found.name == "ROTATION_YAW_315"
    assert remainder == pytest.approx(15.0, abs=1e-9)


def test_custom_rotations() -> None:
    codes = {entry.code: entry for entry in CUSTOM["ardupilot"]}
    assert codes[101].roll == "CUST_ROT1_ROLL"
    assert codes[102].pitch == "CUST_ROT2_PITCH"
    assert codes[101].enable == "CUST_ROT_ENABLE"
    assert codes[100].until == "4.1"
    assert CUSTOM["px4"] == ()
