"""ArduPilot's compass correction against transcriptions of its source and pymavlink's magfit."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from magalign.autopilots.ardupilot import ArduPilotCompass
from magalign.autopilots.rotations import firmware_matrix, listed_rotation

# Float64 arithmetic on values of a few hundred mGauss: a few ulps of 1e3.
EXACT = 1e-9


def _compass(**changes: object) -> ArduPilotCompass:
    values: dict[str, object] = {
        "instance": 2,
        "offsets": [35.0, -120.0, 60.0],
        "diagonals": [1.05, 0.97, 1.02],
        "offdiagonals": [0.02, -0.03, 0.01],
        "scale": 1.1,
        "orientation": 10,
        "motor": [1.5, -0.5, 2.0],
        "motor_type": 2,
        "external": True,
    }
    values.update(changes)
    return ArduPilotCompass(**values)  # type: ignore[arg-type]


def _firmware(compass: ArduPilotCompass, raw: np.ndarray, u: float) -> np.ndarray:
    """accumulate_sample of AP_Compass_Backend.cpp, one sample, step by step as written."""
    mag = [float(c) for c in raw]
    # rotate_field: COMPASS_ORIENTn for an external compass, AHRS_ORIENTATION otherwise.
    code = compass.orientation if compass.external else compass.board_orientation
    mag = list(listed_rotation("ardupilot", code).matrix @ mag)
    # correct_field
    diagonals = list(compass.diagonals)
    if diagonals == [0.0, 0.0, 0.0]:
        diagonals = [1.0, 1.0, 1.0]
    offdiagonals = list(compass.offdiagonals)
    mag = [mag[i] + compass.offsets[i] for i in range(3)]
    if 1 / 1.5 <= compass.scale <= 1.5:  # have_scale_factor, COMPASS_MIN/MAX_SCALE_FACTOR
        mag = [m * compass.scale for m in mag]
    mat = [
        [diagonals[0], offdiagonals[0], offdiagonals[1]],
        [offdiagonals[0], diagonals[1], offdiagonals[2]],
        [offdiagonals[1], offdiagonals[2], diagonals[2]],
    ]
    mag = [sum(mat[r][c] * mag[c] for c in range(3)) for r in range(3)]
    if compass.motor_type in (1, 2):
        mag = [mag[i] + compass.motor[i] * u for i in range(3)]
    return np.array(mag)


def test_correct_follows_the_source_order() -> None:
    rng = np.random.default_rng(21)
    raw = rng.normal(scale=300.0, size=(40, 3))
    current = rng.uniform(0.0, 30.0, size=40)
    for compass in (
        _compass(),
        _compass(scale=0.0),
        _compass(scale=1.6),
        _compass(scale=0.7),
        _compass(diagonals=[0.0, 0.0, 0.0]),
        _compass(external=False, board_orientation=4),
        _compass(motor_type=0),
    ):
        expected = np.array([_firmware(compass, r, c) for r, c in zip(raw, current, strict=True)])
        np.testing.assert_allclose(compass.correct(raw, current=current), expected, atol=EXACT)


def test_throttle_compensation_takes_the_throttle() -> None:
    compass = _compass(motor_type=1)
    raw = np.array([100.0, 200.0, -300.0])
    np.testing.assert_allclose(compass.correct(raw, throttle=0.5), _firmware(compass, raw, 0.5))
    with pytest.raises(ValueError, match="throttle"):
        compass.correct(raw)


def test_raw_from_inverts_correct() -> None:
    rng = np.random.default_rng(22)
    raw = rng.normal(scale=300.0, size=(50, 3))
    current = rng.uniform(0.0, 30.0, size=50)
    compass = _compass(orientation=38)
    field = compass.correct(raw, current=current)
    np.testing.assert_allclose(compass.raw_from(field, current=current), raw, atol=EXACT)
    logged_motor = compass.motor_offsets(50, current=current)
    np.testing.assert_allclose(compass.raw_from(field, motor_offsets=logged_motor), raw, atol=EXACT)


def test_affine_is_the_correction() -> None:
    rng = np.random.default_rng(23)
    raw = rng.normal(scale=300.0, size=(10, 3))
    current = rng.uniform(0.0, 30.0, size=10)
    compass = _compass()
    a, b, k = compass.affine()
    np.testing.assert_allclose(
        raw @ a.T + b + current[:, None] * k, compass.correct(raw, current=current), atol=EXACT
    )


def test_mounting_of_external_internal_and_custom() -> None:
    np.testing.assert_array_equal(_compass().mounting, listed_rotation("ardupilot", 10).matrix)
    internal = _compass(external=False, board_orientation=2, orientation=10)
    np.testing.assert_array_equal(internal.mounting, listed_rotation("ardupilot", 2).matrix)
    custom = _compass(orientation=101, custom_euler=(3.0, -2.0, 30.0))
    np.testing.assert_allclose(custom.mounting, firmware_matrix(3.0, -2.0, 30.0))
    with pytest.raises(ValueError, match="COMPASS_ORIENT2 = 102 is a custom rotation"):
        _ = _compass(orientation=102).mounting


def test_parameter_names_and_round_trip() -> None:
    for instance, suffix, external, dev_id in (
        (1, "", "COMPASS_EXTERNAL", "COMPASS_DEV_ID"),
        (2, "2", "COMPASS_EXTERN2", "COMPASS_DEV_ID2"),
        (3, "3", "COMPASS_EXTERN3", "COMPASS_DEV_ID3"),
    ):
        compass = _compass(instance=instance, device_id=658945, external=False)
        values = compass.parameters()
        assert values[f"COMPASS_OFS{suffix}_Y"] == -120.0
        assert values[f"COMPASS_SCALE{suffix}"] == 1.1
        assert values[external] == 0.0
        assert values[dev_id] == 658945.0
        assert values["COMPASS_MOTCT"] == 2.0
        again = ArduPilotCompass.from_parameters(values, instance)
        assert again.parameters() == values
    custom = _compass(orientation=102, custom_euler=(1.0, 2.0, 3.0))
    values = custom.parameters()
    assert values["CUST_ROT_ENABLE"] == 1.0
    assert values["CUST_ROT2_PITCH"] == 2.0
    assert ArduPilotCompass.from_parameters(values, 2).custom_euler == (1.0, 2.0, 3.0)


def test_check_names_parameter_value_bound_and_source() -> None:
    _compass().check()
    cases = (
        ({"offsets": [1900.0, 0.0, 0.0]}, r"COMPASS_OFS2_X = 1900 .*COMPASS_OFFS_MAX"),
        ({"offsets": [1100.0, 1100.0, 1100.0]}, r"COMPASS_OFS2_\* .*Arming"),
        ({"diagonals": [5.2, 1.0, 1.0]}, r"COMPASS_DIA2_X = 5.2 .*fit_acceptable"),
        ({"offdiagonals": [0.0, -1.0, 0.0]}, r"COMPASS_ODI2_Y = -1 .*fit_acceptable"),
        ({"scale": 1.6}, r"COMPASS_SCALE2 = 1.6 .*have_scale_factor"),
        ({"motor": [0.0, 0.0, 1200.0]}, r"COMPASS_MOT2_Z = 1200 "),
        ({"orientation": 50}, r"COMPASS_ORIENT2 = 50"),
    )
    for changes, pattern in cases:
        with pytest.raises(ValueError, match=pattern) as raised:
            _compass(**changes).check()
        assert "\n" not in str(raised.value)


def _magfit_correct() -> object:
    """correct() of pymavlink's tools/magfit_WMM.py, compiled alone (the script parses argv)."""
    pymavlink = pytest.importorskip("pymavlink")
    from pymavlink.rotmat import Matrix3, Vector3

    source = Path(pymavlink.__file__).parent / "tools" / "magfit_WMM.py"
    if not source.exists():
        pytest.skip("pymavlink has no tools/magfit_WMM.py")
    tree = ast.parse(source.read_text(encoding="utf-8"))
    (function,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "correct"]
    namespace: dict[str, object] = {
        "Vector3": Vector3,
        "Matrix3": Matrix3,
        "math": math,
        "CMOT_MODE_NONE": 0,
        "CMOT_MODE_THROTTLE": 1,
        "CMOT_MODE_CURRENT": 2,
    }
    exec(compile(ast.Module(body=[function], type_ignores=[]), str(source), "exec"), namespace)
    return namespace["correct"]


class _Message:
    def __init__(self, **fields: float) -> None:
        self.__dict__.update(fields)


def test_agrees_with_pymavlink_magfit_wmm() -> None:
    correct = _magfit_correct()
    from pymavlink.rotmat import Vector3

    compass = _compass(orientation=0)
    rng = np.random.default_rng(24)
    for raw, current in zip(
        rng.normal(scale=300.0, size=(20, 3)), rng.uniform(0.0, 30.0, size=20), strict=True
    ):
        c = _Message(
            offsets=Vector3(*compass.offsets),
            diag=Vector3(*compass.diagonals),
            offdiag=Vector3(*compass.offdiagonals),
            cmot=Vector3(*compass.motor),
            cmot_mode=2,
            scaling=compass.scale,
        )
        mag = _Message(MagX=raw[0], MagY=raw[1], MagZ=raw[2])
        theirs = correct(mag, _Message(Curr=current), None, c)  # type: ignore[operator]
        ours = compass.correct(raw, current=current)
        np.testing.assert_allclose(ours, [theirs.x, theirs.y, theirs.z], atol=EXACT)


LOGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "logs"


def test_real_log_parameters_and_logged_offsets() -> None:
    mavutil = pytest.importorskip("pymavlink.mavutil")
    path = LOGS / "ardupilot_copter462_two_compasses.bin"
    if not path.exists():
        pytest.skip(f"{path} is absent")
    log = mavutil.mavlink_connection(str(path))
    parameters: dict[str, float] = {}
    magnetometers: list[object] = []
    try:
        while (message := log.recv_match(type=["PARM", "MAG"])) is not None:
            if message.get_type() == "PARM":
                parameters[message.Name] = message.Value
            else:
                magnetometers.append(message)
    finally:
        log.close()
    assert magnetometers
    for message in magnetometers:
        instance = int(message.I) + 1  # type: ignore[attr-defined]
        compass = ArduPilotCompass.from_parameters(parameters, instance)
        compass.check()
        # MAG logs the offsets as int16: the cast truncates toward zero (-204.84 is -204).
        logged = [message.OfsX, message.OfsY, message.OfsZ]  # type: ignore[attr-defined]
        assert logged == [int(value) for value in compass.offsets]
        field = np.array([message.MagX, message.MagY, message.MagZ], dtype=float)  # type: ignore[attr-defined]
        motor = np.array([message.MOX, message.MOY, message.MOZ], dtype=float)  # type: ignore[attr-defined]
        raw = compass.raw_from(field, motor_offsets=motor)
        np.testing.assert_allclose(compass.correct(raw), field, atol=EXACT)
    first = ArduPilotCompass.from_parameters(parameters, 1)
    second = ArduPilotCompass.from_parameters(parameters, 2)
    assert (first.external, second.external) == (True, False)
    assert (first.device_id, second.device_id) == (592905, 658945)
