"""PX4's magnetometer correction against a transcription of calibration::Magnetometer."""

from __future__ import annotations

from pathlib import Path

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
    with pytest.raises(ValueError, match="throttle 0-1"):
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


LOGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "logs"

# vehicle_magnetometer is published at SENS_MAG_RATE as the mean of the sensor_mag samples since
# the last publication, and logged here at 2 Hz while sensor_mag is logged at 1 Hz during a
# flight: interpolated between its samples it differs from one corrected reading by the field's
# change over half a second (about 10 mG median in this log). The uncorrected readings differ
# by 80-150 mG, so the correction must at least halve the median distance.
CORRECTED_FRACTION = 0.5
# float32 rounding of a rotated reading of about 0.5 G.
FLOAT32 = 1e-6


def _ulog(name: str) -> object:
    pyulog = pytest.importorskip("pyulog")
    path = LOGS / name
    if not path.exists():
        pytest.skip(f"{path} is absent")
    return pyulog.ULog(str(path))


def _series(ulog: object, topic: str) -> list[object]:
    return [d for d in ulog.data_list if d.name == topic]  # type: ignore[attr-defined]


def _vectors(data: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    if prefix:
        return np.column_stack([data[f"{prefix}[{k}]"] for k in range(3)])
    return np.column_stack([data["x"], data["y"], data["z"]])


def test_real_v1_12_log_is_corrected_as_the_firmware_does() -> None:
    ulog = _ulog("px4_fmuv5_two_mags.ulg")
    parameters = ulog.initial_parameters  # type: ignore[attr-defined]
    assert sensor_mag_is_raw(str(ulog.msg_info_dict["ver_sw_release"]))  # type: ignore[attr-defined]
    vehicle = {d.data["device_id"][0]: d for d in _series(ulog, "vehicle_magnetometer")}
    for sensor in _series(ulog, "sensor_mag"):
        device = int(sensor.data["device_id"][0])
        (index,) = [i for i in range(4) if parameters.get(f"CAL_MAG{i}_ID") == device]
        mag = PX4Magnetometer.from_parameters(parameters, index)
        raw = _vectors(sensor.data, "")
        times = sensor.data["timestamp_sample"]
        out = vehicle[device].data
        inside = (times >= out["timestamp_sample"][0]) & (times <= out["timestamp_sample"][-1])
        published = _vectors(out, "magnetometer_ga")
        expected = np.column_stack(
            [np.interp(times[inside], out["timestamp_sample"], published[:, k]) for k in range(3)]
        )
        corrected = np.median(np.linalg.norm(mag.correct(raw[inside]) - expected, axis=1))
        uncorrected = np.median(np.linalg.norm(raw[inside] - expected, axis=1))
        assert corrected < CORRECTED_FRACTION * uncorrected


def test_real_v1_11_log_has_calibrated_sensor_mag() -> None:
    ulog = _ulog("px4_cubeorange_two_mags.ulg")
    parameters = ulog.initial_parameters  # type: ignore[attr-defined]
    assert not sensor_mag_is_raw(str(ulog.msg_info_dict["ver_sw_release"]))  # type: ignore[attr-defined]
    (out,) = _series(ulog, "vehicle_magnetometer")
    published = _vectors(out.data, "magnetometer_ga")
    # The primary (CAL_MAG1_EN = 1) is the external 592905 with CAL_MAG1_ROT = 0: up to v1.11
    # vehicle_magnetometer is its sensor_mag turned by CAL_MAG1_ROT alone, the offsets and
    # scales having been applied in the driver.
    (sensor,) = [d for d in _series(ulog, "sensor_mag") if d.data["device_id"][0] == 592905]
    rotation = listed_rotation("px4", int(parameters["CAL_MAG1_ROT"])).matrix
    raw = _vectors(sensor.data, "")
    expected = np.column_stack(
        [
            np.interp(sensor.data["timestamp"], out.data["timestamp"], published[:, k])
            for k in range(3)
        ]
    )
    np.testing.assert_allclose(raw @ rotation.T, expected, atol=FLOAT32)
