"""PX4's magnetometer correction against a transcription of calibration::Magnetometer."""

from __future__ import annotations

import numpy as np
import pytest

from magalign.autopilots.px4 import PX4Magnetometer, sensor_mag_is_raw
from magalign.autopilots.rotations import firmware_matrix, listed_rotation

# Float64 arithmetic on values below a few Gauss.
EXACT = 1e-12


def _mag(**changes: object) -> PX4Magnetometer:
    values: dict[str, object] = {
        "index": 1,
        "device_id": 396825,
        "offsets": [0.05, -0.12, 0.08],
        "scales": [1.04, 0.96, 1.01],
        "offdiagonals": [0.02, -0.01, 0.03],
        "rotation": 6,
        "compensation": [0.4, -0.2, 0.9],
        "compensation_type": 2,
        "priority": 75,
        "board_rotation": 2,
        "board_offsets": (0.5, -1.0, 2.0),
    }
    values.update(changes)
    return PX4Magnetometer(**values)  # type: ignore[arg-type]


def _firmware(mag: PX4Magnetometer, data: np.ndarray, power: float) -> np.ndarray:
    """Magnetometer::Correct with set_rotation, set_scale and set_offdiagonal, transcribed."""
    s = mag.scales
    o = mag.offdiagonals
    scale = np.array([[s[0], o[0], o[1]], [o[0], s[1], o[2]], [o[1], o[2], s[2]]])
    code = mag.board_rotation if mag.rotation == -1 else mag.rotation
    rotation = firmware_matrix(*mag.board_offsets) @ listed_rotation("px4", code).matrix
    return rotation @ (scale @ ((data + power * mag.compensation) - mag.offsets))


def test_correct_is_magnetometer_correct() -> None:
    rng = np.random.default_rng(31)
    raw = rng.normal(scale=0.3, size=(30, 3))
    power = rng.uniform(0.0, 0.04, size=30)  # battery current in kA
    for mag in (_mag(), _mag(rotation=-1), _mag(compensation_type=0), _mag(rotation=38)):
        expected = np.array([_firmware(mag, r, p) for r, p in zip(raw, power, strict=True)])
        if mag.compensation_type == 0:
            expected = np.array([_firmware(mag, r, 0.0) for r in raw])
        np.testing.assert_allclose(mag.correct(raw, power=power), expected, atol=EXACT)


def test_raw_from_and_affine() -> None:
    rng = np.random.default_rng(32)
    raw = rng.normal(scale=0.3, size=(30, 3))
    power = rng.uniform(0.0, 1.0, size=30)
    mag = _mag(compensation_type=1)
    corrected = mag.correct(raw, power=power)
    np.testing.assert_allclose(mag.raw_from(corrected, power=power), raw, atol=EXACT)
    a, b, k = mag.affine()
    np.testing.assert_allclose(raw @ a.T + b + power[:, None] * k, corrected, atol=EXACT)
    with pytest.raises(ValueError, match="power"):
        mag.correct(raw)


def test_non_positive_scales_are_ignored_as_set_scale_does() -> None:
    mag = _mag(scales=[1.2, 0.0, 1.0], offdiagonals=[0.0, 0.0, 0.0])
    np.testing.assert_array_equal(mag.scale_matrix, np.eye(3))
    with pytest.raises(ValueError, match=r"CAL_MAG1_YSCALE = 0 .*set_scale"):
        mag.check()


def test_parameters_round_trip_and_names() -> None:
    mag = _mag()
    values = mag.parameters()
    assert values["CAL_MAG1_ID"] == 396825.0
    assert values["CAL_MAG1_YOFF"] == -0.12
    assert values["CAL_MAG1_ZODIAG"] == 0.03
    assert values["CAL_MAG1_XCOMP"] == 0.4
    assert values["CAL_MAG1_ROT"] == 6.0
    assert values["CAL_MAG1_PRIO"] == 75.0
    assert values["CAL_MAG_COMP_TYP"] == 2.0
    assert values["SENS_BOARD_Z_OFF"] == 2.0
    assert PX4Magnetometer.from_parameters(values, 1).parameters() == values


def test_check_bounds() -> None:
    _mag().check()
    with pytest.raises(ValueError, match=r"CAL_MAG1_XOFF = 1.5 .*MAG_MAX_OFFSET_LEN"):
        _mag(offsets=[1.5, 0.0, 0.0]).check()
    with pytest.raises(ValueError, match=r"CAL_MAG1_ROT = 48"):
        _mag(rotation=48).check()
    with pytest.raises(ValueError, match=r"CAL_MAG1_PRIO = 101"):
        _mag(priority=101).check()
    with pytest.raises(ValueError, match="custom rotation"):
        _mag(custom_euler=(0.0, 0.0, 10.0))


def test_sensor_mag_is_raw_from_v1_12() -> None:
    assert not sensor_mag_is_raw("v1.11.3")
    assert sensor_mag_is_raw("v1.12.0")
    assert sensor_mag_is_raw("1.15.4")
    # ver_sw_release 0xAABBCCTT: v1.10.1 release and v1.14.0 release.
    assert not sensor_mag_is_raw(str(0x010A01FF))
    assert sensor_mag_is_raw(hex(0x010E00FF))
    assert sensor_mag_is_raw(None)
