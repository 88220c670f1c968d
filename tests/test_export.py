"""A calibration of one compass as ArduPilot's or PX4's parameters, replayed by the firmware."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magalign import fit_alignment, fit_array, fit_intrinsic
from magalign.autopilots.ardupilot import ArduPilotCompass
from magalign.autopilots.export import (
    APPROXIMATION_LIMIT_DEGREES,
    ExportError,
    export_parameters,
    map_error_degrees,
)
from magalign.autopilots.px4 import PX4Magnetometer
from magalign.autopilots.rotations import listed_rotation
from magalign.errors import command_line_vocabulary

REPLAY_RELATIVE = 1e-6
"""The issue's replay requirement: the firmware's correction of the exported parameters equals
magalign's to 1e-6 of the field (float64 here; the firmware's float32 would give ~1e-7)."""

FIELD_NT = np.array([20_000.0, 1_000.0, 45_000.0])
"""A mid-latitude field, NED, nT (about 500 mGauss)."""

NOISE_NT = 30.0
"""Per-axis noise of a hobby compass (0.3 mGauss)."""

ROWS = 3000

SOFT = np.array([[1.05, 0.02, 0.0], [0.02, 0.97, 0.01], [0.0, 0.01, 1.0]])
HARD_NT = np.array([1_000.0, -2_000.0, 500.0])
INTERFERENCE_NT_PER_A = np.array([50.0, -30.0, 20.0])


def flight(
    mounting: np.ndarray, *, seed: int = 0, interference: bool = False, rows: int = ROWS
) -> dict[str, np.ndarray]:
    """A tumble: the body field, a compass's raw readings and the current, all seeded.

    The compass reads ``raw = (mounting @ SOFT)^-1 (body - k c) - HARD``: its field in its own
    axes, distorted by soft iron, offset by hard iron, and (optionally) the motors' field.
    """
    rng = np.random.default_rng(seed)
    body = Rotation.random(rows, random_state=seed).inv().apply(FIELD_NT)
    current = rng.uniform(0.0, 40.0, rows)
    disturbed = body - (np.outer(current, INTERFERENCE_NT_PER_A) if interference else 0.0)
    raw = disturbed @ np.linalg.inv(mounting @ SOFT).T - HARD_NT
    return {
        "body": body + rng.normal(0.0, NOISE_NT, body.shape),
        "raw": raw + rng.normal(0.0, NOISE_NT, raw.shape),
        "current": current,
    }


def turned(code: int, degrees: tuple[float, float, float], firmware: str = "ardupilot"):
    extra = Rotation.from_rotvec(np.deg2rad(degrees)).as_matrix()
    return extra @ listed_rotation(firmware, code).matrix


def replay(export, raw_nt: np.ndarray, current: np.ndarray | None) -> np.ndarray:
    """The firmware's correction of raw readings (nT in, nT out) with the exported values."""
    if export.firmware == "ardupilot":
        mgauss = export.compass.correct(raw_nt / 100.0, current=current)
        return np.asarray(mgauss) * 100.0
    power = None if current is None else current / 1000.0  # PX4's UpdatePower: kA
    gauss = export.compass.correct(raw_nt / 1e5, power=power)
    return np.asarray(gauss) * 1e5


def assert_replays(expected: np.ndarray, replayed: np.ndarray) -> None:
    scale = float(np.max(np.linalg.norm(expected, axis=1)))
    assert float(np.max(np.abs(replayed - expected))) < REPLAY_RELATIVE * scale


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
@pytest.mark.parametrize("interference", [False, True])
def test_an_alignment_on_a_listed_rotation_replays(firmware: str, interference: bool) -> None:
    data = flight(turned(4, (0, 0, 0), firmware), interference=interference)
    current = data["current"] if interference else None
    fit = fit_alignment(
        data["body"], data["raw"], model="affine", current=current,
        sensor_name="compass2" if firmware == "ardupilot" else "mag1", reference_name="body",
    )  # fmt: skip
    export = export_parameters(fit, firmware=firmware)
    assert export.rotation.startswith("ROTATION_YAW_180")
    # Snapped to the listed rotation: the symmetric factor recomputed, an error within noise.
    assert export.approximation_degrees < 0.01
    # The interference term is written exactly; the error in direction is the field's.
    motor = 0.0 if current is None else np.outer(current, fit.interference)
    expected = fit.apply(data["raw"], current=current) - motor
    replayed = replay(export, data["raw"], current) - motor
    # Not exact (the noise's asymmetric part is dropped), but within the stated angle.
    angle = np.degrees(np.arccos(np.clip(
        np.sum(expected * replayed, axis=1)
        / np.linalg.norm(expected, axis=1) / np.linalg.norm(replayed, axis=1), -1, 1)))  # fmt: skip
    assert float(np.max(angle)) <= export.approximation_degrees + 1e-9


def exact_alignment(mounting: np.ndarray, firmware: str, current: bool):
    """A fitted alignment whose matrix is set to W @ mounting (PX4: mounting @ S), exactly."""
    data = flight(mounting, interference=current)
    fit = fit_alignment(
        data["body"],
        data["raw"],
        model="affine",
        current=data["current"] if current else None,
        sensor_name="compass2" if firmware == "ardupilot" else "mag1",
        reference_name="compass1" if firmware == "ardupilot" else "mag0",
    )
    w = (SOFT + SOFT.T) / 2
    return replace(fit, matrix=w @ mounting if firmware == "ardupilot" else mounting @ w)


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
@pytest.mark.parametrize("current", [False, True])
def test_an_exactly_listed_alignment_replays_to_1e6(firmware: str, current: bool) -> None:
    mounting = listed_rotation(firmware, 10).matrix
    fit = exact_alignment(mounting, firmware, current)
    export = export_parameters(fit, firmware=firmware)
    assert export.approximation_degrees == 0.0
    data = flight(mounting, seed=5, interference=current)
    c = data["current"] if current else None
    assert_replays(fit.apply(data["raw"], current=c), replay(export, data["raw"], c))


@pytest.mark.parametrize("current", [False, True])
def test_a_turn_beyond_the_list_is_a_custom_rotation_in_ardupilot(current: bool) -> None:
    data = flight(turned(4, (3.0, -1.0, 0.5)), interference=current)
    c = data["current"] if current else None
    fit = fit_alignment(data["body"], data["raw"], model="affine", current=c,
                        sensor_name="compass2", reference_name="compass1")  # fmt: skip
    export = export_parameters(fit, firmware="ardupilot")
    assert export.parameters["COMPASS_ORIENT2"] == 102
    assert export.parameters["CUST_ROT_ENABLE"] == 1
    assert export.approximation_degrees == 0.0
    assert_replays(fit.apply(data["raw"], current=c), replay(export, data["raw"], c))
    if current:
        assert export.parameters["COMPASS_MOTCT"] == 2
        # mGauss per A from nT per A.
        np.testing.assert_allclose(
            [export.parameters[f"COMPASS_MOT2_{a}"] for a in "XYZ"],
            fit.interference / 100.0,
        )


def test_px4_approximates_a_small_turn_and_refuses_a_large_one() -> None:
    small = flight(turned(4, (0.6, 0, 0), "px4"))
    fit = fit_alignment(small["body"], small["raw"], model="affine", sensor_name="mag1")
    export = export_parameters(fit, firmware="px4")
    assert export.parameters["CAL_MAG1_ROT"] == 4
    # The dropped 0.6° turn is the error, to within what the fit knows of it.
    assert export.approximation_degrees == pytest.approx(0.6, abs=0.05)
    assert any("approximated" in line for line in export.comments)
    large = flight(turned(4, (0, 0, 12.0), "px4"))
    fit = fit_alignment(large["body"], large["raw"], model="affine", sensor_name="mag1")
    with pytest.raises(
        ExportError, match=r"PX4 cannot hold this rotation.*12\.\d\d°.*approximate=True"
    ):
        export_parameters(fit, firmware="px4")
    export = export_parameters(fit, firmware="px4", approximate=True)
    assert export.approximation_degrees > APPROXIMATION_LIMIT_DEGREES
    assert export.parameters["CAL_MAG1_ROT"] == 4  # yaw 180 is nearest to yaw 192


def test_the_refusal_names_the_flag_on_the_command_line() -> None:
    large = flight(turned(0, (0, 0, 20.0), "px4"))
    fit = fit_alignment(large["body"], large["raw"], model="affine", sensor_name="mag1")
    with (
        command_line_vocabulary({"approximate": "--approximate"}),
        pytest.raises(ExportError, match=r"accept it with --approximate\.$"),
    ):
        export_parameters(fit, firmware="px4")


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_an_intrinsic_calibration_replays(firmware: str) -> None:
    data = flight(np.eye(3))
    fit = fit_intrinsic(data["raw"], field=float(np.linalg.norm(FIELD_NT)), sensor_name="compass1")
    export = export_parameters(fit, firmware=firmware, instance=1)
    assert export.approximation_degrees == 0.0
    assert_replays(fit.apply(data["raw"]), replay(export, data["raw"], None))


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_every_sensor_of_an_array_replays(firmware: str) -> None:
    data = flight(np.eye(3), rows=2000)
    other = flight(turned(2, (2.0, 0, 0)), rows=2000)
    # The same tumble seen by two compasses: the second one's raw readings of the same field.
    raw2 = data["body"] @ np.linalg.inv(turned(2, (2.0, 0, 0)) @ SOFT).T - HARD_NT * 0.5
    del other
    names = ("compass1", "compass2") if firmware == "ardupilot" else ("mag0", "mag1")
    array = fit_array({names[0]: data["raw"], names[1]: raw2}, reference=names[0],
                      field=float(np.linalg.norm(FIELD_NT)))  # fmt: skip
    corrected = array.apply({names[0]: data["raw"], names[1]: raw2})
    for name, raw in ((names[0], data["raw"]), (names[1], raw2)):
        export = export_parameters(array, firmware=firmware, sensor=name, approximate=True)
        if export.approximation_degrees == 0.0:
            assert_replays(corrected[name], replay(export, raw, None))
        else:
            assert firmware == "px4"  # no custom rotation: approximated, within its angle
            assert export.approximation_degrees < APPROXIMATION_LIMIT_DEGREES * 3


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_the_reference_parameters_in_force_are_composed(firmware: str) -> None:
    # The reference's own correction in force: offsets, soft iron, a rotation, a current term.
    if firmware == "ardupilot":
        ref_model = ArduPilotCompass(
            instance=1, offsets=np.array([10.0, -5.0, 3.0]), diagonals=np.array([1.02, 0.99, 1.0]),
            offdiagonals=np.array([0.01, 0.0, -0.01]), orientation=0,
            motor=np.array([0.2, -0.1, 0.3]), motor_type=2,
        )  # fmt: skip
        names = ("compass1", "compass2")
    else:
        ref_model = PX4Magnetometer(
            index=0, offsets=np.array([0.1, -0.05, 0.03]), scales=np.array([1.02, 0.99, 1.0]),
            offdiagonals=np.array([0.01, 0.0, -0.01]), rotation=0,
            compensation=np.array([0.2, -0.1, 0.3]), compensation_type=2,
        )  # fmt: skip
        names = ("mag0", "mag1")
    data = flight(turned(0, (0, 0, 0)), interference=True)
    fit = fit_alignment(data["body"], data["raw"], model="affine", current=data["current"],
                        reference_name=names[0], sensor_name=names[1])  # fmt: skip
    # Chosen so that the composed matrix is symmetric (no rotation): exactly representable by
    # both firmwares, so replayed to 1e-6.
    a_reference = ref_model.affine()[0]
    fit = replace(fit, matrix=np.linalg.solve(a_reference, (SOFT + SOFT.T) / 2))
    export = export_parameters(fit, firmware=firmware, reference_parameters=ref_model.parameters())
    assert any("composed" in line for line in export.comments)
    reference_raw = fit.apply(data["raw"], current=data["current"])
    expected = replay(type("E", (), {"firmware": firmware, "compass": ref_model})(),
                      reference_raw, data["current"])  # fmt: skip
    assert export.approximation_degrees == 0.0
    assert_replays(expected, replay(export, data["raw"], data["current"]))


def test_without_reference_parameters_the_reference_is_said_uncorrected() -> None:
    data = flight(np.eye(3))
    fit = fit_alignment(data["body"], data["raw"], model="affine", sensor_name="compass2",
                        reference_name="compass1")  # fmt: skip
    export = export_parameters(fit, firmware="ardupilot")
    assert any("taken as uncorrected" in line for line in export.comments)


def test_an_out_of_bounds_diagonal_is_refused_naming_it_its_bound_and_why() -> None:
    data = flight(np.eye(3))
    fit = fit_alignment(data["body"], data["raw"], model="affine", sensor_name="compass2")
    big = replace(fit, matrix=np.diag([6.1, 1.0, 1.0]))
    with pytest.raises(
        ExportError,
        match=r"^COMPASS_DIA2_X = 6\.1 is outside ArduPilot's 0\.2 < value < 5 "
        r"\(CompassCalibrator::fit_acceptable\): the fit scales compass2's x axis by 6\.1, "
        r"which suggests the wrong unit",
    ):
        export_parameters(big, firmware="ardupilot")


def test_an_out_of_bounds_offset_is_refused_for_px4() -> None:
    data = flight(np.eye(3))
    fit = fit_alignment(data["body"], data["raw"], model="affine", sensor_name="mag0")
    far = replace(fit, offset=np.array([2e5, 0.0, 0.0]))  # 2 G: beyond PX4's 1.3 G
    with pytest.raises(
        ExportError,
        match=r"^CAL_MAG0_XOFF = -1\.9\d* is outside PX4's \|value\| <= 1\.3 G .*: "
        r"the fit puts mag0's zero-field reading -1\.9\d* G from zero",
    ):
        export_parameters(far, firmware="px4")


def test_counts_unit_magnitude_and_instances_are_refused_in_one_line() -> None:
    data = flight(np.eye(3))
    counts = fit_alignment(data["body"], data["raw"], model="affine", unit="counts",
                           sensor_name="compass2")  # fmt: skip
    with pytest.raises(ExportError, match="in counts, which have no physical scale"):
        export_parameters(counts, firmware="ardupilot")
    unit = fit_intrinsic(data["raw"], sensor_name="compass1")
    with pytest.raises(ExportError, match="fitted to unit magnitude"):
        export_parameters(unit, firmware="ardupilot")
    fit = fit_alignment(data["body"], data["raw"], model="affine", sensor_name="front")
    with pytest.raises(
        ExportError, match=r"Its name 'front' does not say; give `instance` \(1, 2, 3\)"
    ):
        export_parameters(fit, firmware="ardupilot")
    with pytest.raises(ExportError, match=r"numbers its compasses 0, 1, 2, 3; got instance=4"):
        export_parameters(fit, firmware="px4", instance=4)
    fourth = fit_alignment(data["body"], data["raw"], model="affine", sensor_name="compass4")
    with pytest.raises(ExportError, match=r"'compass4' would be compass number 4"):
        export_parameters(fourth, firmware="ardupilot")


def test_the_map_error_is_the_angle_of_a_pure_turn() -> None:
    turn = Rotation.from_rotvec(np.deg2rad([0, 0, 3.0])).as_matrix()
    assert map_error_degrees(np.eye(3), turn) == pytest.approx(3.0, abs=1e-3)
    assert map_error_degrees(SOFT, SOFT) < 1e-9


END_TO_END_SIGMAS = 4.0
"""Each recovered value within 4 of the fit's standard errors of the truth: a false failure
about once in 16,000 per value, for the ~20 values checked."""


def test_end_to_end_fit_export_replay_recovers_the_truth() -> None:
    """Known offsets, soft iron, a listed rotation plus 2.5°, current interference: the
    firmware's correction of the exported parameters gives the true body field."""
    mounting = turned(4, (0.0, 2.5, 0.0))
    data = flight(mounting, seed=11, interference=True, rows=5000)
    fit = fit_alignment(data["body"], data["raw"], model="affine", current=data["current"],
                        sensor_name="compass2", reference_name="compass1")  # fmt: skip
    export = export_parameters(fit, firmware="ardupilot")
    assert export.mounting is not None
    assert export.mounting.listed.code == 4
    verdict = re.fullmatch(
        r"compass2 is mounted yaw 180°, plus (\d+\.\d+)° ± (\d+\.\d+)° about y",
        export.mounting.verdict(),
    )
    assert verdict is not None, export.mounting.verdict()
    # The printed rest is the truth within its printed standard error (rounded to 0.001°).
    rest, rest_stderr = float(verdict.group(1)), float(verdict.group(2))
    assert abs(rest - 2.5) < END_TO_END_SIGMAS * rest_stderr + 0.001
    stderr = fit.stderr
    assert stderr is not None
    # The firmware's map equals magalign's, which is the truth within the fit's errors.
    truth_matrix = mounting @ SOFT
    truth_offset = truth_matrix @ HARD_NT
    np.testing.assert_array_less(
        np.abs(fit.matrix - truth_matrix).ravel(), END_TO_END_SIGMAS * stderr[:9]
    )
    np.testing.assert_array_less(
        np.abs(fit.offset - truth_offset), END_TO_END_SIGMAS * stderr[9:12]
    )
    np.testing.assert_array_less(
        np.abs(fit.interference - INTERFERENCE_NT_PER_A), END_TO_END_SIGMAS * stderr[12:15]
    )
    clean = flight(mounting, seed=12, interference=True, rows=500)
    replayed = replay(export, clean["raw"], clean["current"])
    assert_replays(fit.apply(clean["raw"], current=clean["current"]), replayed)
    # Against the true field: the fit's error plus the noise on the raw readings.
    residual = np.sqrt(np.mean(np.sum((replayed - clean["body"]) ** 2, axis=1)))
    assert residual < 3 * np.sqrt(2 * 3) * NOISE_NT


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_an_internal_compass_keeps_the_boards_rotation(firmware: str) -> None:
    """An internal compass turns with the board: its rotation is fixed, so only a map whose
    rotation is the board's is exact, and another one is approximated (or refused)."""
    if firmware == "ardupilot":
        in_force = {"COMPASS_EXTERN2": 0.0, "AHRS_ORIENTATION": 2.0}  # yaw 90
        name, orientation = "compass2", "COMPASS_ORIENT2"
    else:
        in_force = {"CAL_MAG1_ROT": -1.0, "SENS_BOARD_ROT": 2.0}
        name, orientation = "mag1", "CAL_MAG1_ROT"
    board = listed_rotation(firmware, 2).matrix
    data = flight(board, seed=3)
    fit = fit_alignment(data["body"], data["raw"], model="affine", sensor_name=name)
    w = (SOFT + SOFT.T) / 2
    fit = replace(fit, matrix=w @ board if firmware == "ardupilot" else board @ w)
    export = export_parameters(fit, firmware=firmware, reference_parameters=in_force)
    assert orientation not in export.parameters  # the board's rotation is left as it is
    assert any("internal" in line for line in export.comments)
    assert export.approximation_degrees == 0.0
    assert_replays(fit.apply(data["raw"]), replay(export, data["raw"], None))
    turned_fit = replace(fit, matrix=turned(0, (0, 0, 5.0), firmware) @ fit.matrix)
    with pytest.raises(ExportError, match=r"cannot hold this rotation: the nearest it can, "):
        export_parameters(turned_fit, firmware=firmware, reference_parameters=in_force)


def test_the_tolerance_of_a_listed_rotation_follows_the_fits_covariance() -> None:
    """A rest within noise snaps to the listed rotation; a significant one does not."""
    noisy_fit = fit_alignment(
        *(lambda d: (d["body"], d["raw"]))(flight(turned(2, (0, 0, 0)), rows=200)),
        model="affine",
        sensor_name="compass2",
    )
    assert noisy_fit.covariance is not None
    assert export_parameters(noisy_fit, firmware="ardupilot").parameters["COMPASS_ORIENT2"] == 2
    data = flight(turned(2, (0, 0, 0.5)))
    fit = fit_alignment(data["body"], data["raw"], model="affine", sensor_name="compass2")
    # 0.5° is hundreds of standard errors here: ArduPilot's custom rotation, exactly.
    assert export_parameters(fit, firmware="ardupilot").parameters["COMPASS_ORIENT2"] == 102


def test_px4s_board_level_adjustment_is_part_of_the_rotation() -> None:
    """SENS_BOARD_X/Y/Z_OFF turn every magnetometer: the listed rotation is found after it."""
    from magalign.autopilots.rotations import firmware_matrix

    in_force = {"CAL_MAG1_ROT": 0.0, "SENS_BOARD_X_OFF": 1.5, "SENS_BOARD_Y_OFF": -0.7}
    level = firmware_matrix(1.5, -0.7, 0.0)
    mounting = level @ listed_rotation("px4", 6).matrix
    data = flight(mounting, seed=9)
    fit = fit_alignment(data["body"], data["raw"], model="affine", sensor_name="mag1")
    fit = replace(fit, matrix=mounting @ (SOFT + SOFT.T) / 2)
    export = export_parameters(fit, firmware="px4", reference_parameters=in_force)
    assert export.parameters["CAL_MAG1_ROT"] == 6
    assert export.approximation_degrees == 0.0
    assert_replays(fit.apply(data["raw"]), replay(export, data["raw"], None))


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_a_throttle_is_compensated_by_throttle(firmware: str) -> None:
    mounting = listed_rotation(firmware, 0).matrix
    data = flight(mounting, seed=10, interference=True)
    throttle = data["current"] / 40.0  # 0-1; the field per unit throttle is 40 times that per A
    name = "compass2" if firmware == "ardupilot" else "mag1"
    fit = fit_alignment(data["body"], data["raw"], model="affine", current=throttle,
                        current_name="throttle", sensor_name=name)  # fmt: skip
    fit = replace(fit, matrix=(SOFT + SOFT.T) / 2)
    export = export_parameters(fit, firmware=firmware)
    kind = "COMPASS_MOTCT" if firmware == "ardupilot" else "CAL_MAG_COMP_TYP"
    assert export.parameters[kind] == 1
    expected = fit.apply(data["raw"], current=throttle)
    if firmware == "ardupilot":
        replayed = export.compass.correct(data["raw"] / 100.0, throttle=throttle) * 100.0
    else:
        replayed = export.compass.correct(data["raw"] / 1e5, power=throttle) * 1e5
    assert_replays(expected, replayed)


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_an_intrinsic_calibration_keeps_the_mounting_rotation_in_force(firmware: str) -> None:
    """An intrinsic calibration holds no mounting: the rotation in force stays, exactly."""
    data = flight(np.eye(3), seed=13)
    fit = fit_intrinsic(data["raw"], field=float(np.linalg.norm(FIELD_NT)))
    if firmware == "ardupilot":
        in_force, orientation, instance = {"COMPASS_ORIENT2": 4.0}, "COMPASS_ORIENT2", 2
    else:
        in_force, orientation, instance = {"CAL_MAG2_ROT": 4.0}, "CAL_MAG2_ROT", 2
    export = export_parameters(
        fit, firmware=firmware, instance=instance, reference_parameters=in_force
    )
    assert export.parameters[orientation] == 4
    assert export.approximation_degrees == 0.0
    assert any("turned into the body frame" in line for line in export.comments)
    yaw_180 = listed_rotation(firmware, 4).matrix
    assert_replays(fit.apply(data["raw"]) @ yaw_180.T, replay(export, data["raw"], None))


def test_ardupilot_takes_the_custom_rotation_no_one_else_uses() -> None:
    data = flight(turned(4, (0, 0, 3.0)), seed=14)
    fit = fit_alignment(data["body"], data["raw"], model="affine", sensor_name="compass2")
    # compass1 already has ROTATION_CUSTOM_2: compass2 gets ROTATION_CUSTOM_1, exactly.
    export = export_parameters(
        fit, firmware="ardupilot", reference_parameters={"COMPASS_ORIENT": 102.0}
    )
    assert export.parameters["COMPASS_ORIENT2"] == 101
    assert "CUST_ROT1_YAW" in export.parameters
    assert export.approximation_degrees == 0.0
    # Both taken: the nearest listed rotation, and a 3° error is refused without approximate.
    both = {"COMPASS_ORIENT": 102.0, "AHRS_ORIENTATION": 101.0}
    with pytest.raises(ExportError, match=r"the nearest it can, ROTATION_YAW_180 \(code 4\)"):
        export_parameters(fit, firmware="ardupilot", reference_parameters=both)
    export = export_parameters(
        fit, firmware="ardupilot", reference_parameters=both, approximate=True
    )
    assert export.parameters["COMPASS_ORIENT2"] == 4
    assert any("custom rotations (101, 102) are used" in line for line in export.comments)


def test_an_alignment_to_an_uncorrected_reference_says_what_its_mounting_is_against():
    # H = D_ref R_ref^T R D^-1: with the reference's soft iron in it, the rotation part is not
    # the mounting alone, and the export says so; a rotation model or a composed one does not.
    import magalign as ma

    sim = ma.simulate(3000, misalignment=[0.3, -0.2, 0.1], noise=1.0, rng=4)
    alignment = ma.fit_alignment(
        sim.reference, sim.sensor, model="affine", reference_name="compass1", sensor_name="compass2"
    )
    export = export_parameters(alignment, firmware="ardupilot", instance=2)
    assert export.mounting_note is not None
    assert "compass1's readings as fitted, uncorrected" in export.mounting_note
    assert any("soft iron is in this rotation" in line for line in export.comments)
    composed = export_parameters(
        alignment, firmware="ardupilot", instance=2, reference_parameters={"COMPASS_EXTERN2": 1}
    )
    assert composed.mounting_note is not None
    assert "this fit's alone" in composed.mounting_note
    rotation = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    assert export_parameters(rotation, firmware="ardupilot", instance=2).mounting_note is None


def test_an_ardupilot_rotation_without_the_parameters_in_force_says_it_assumes_external():
    import magalign as ma

    sim = ma.simulate(3000, misalignment=[np.pi / 2, 0.0, 0.0], noise=1.0, rng=5)
    rotation = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    export = export_parameters(rotation, firmware="ardupilot", instance=2)
    assert export.parameters["COMPASS_ORIENT2"] != 0
    assert any("Assumes compass2 is set external" in caveat for caveat in export.caveats)
    assert set(export.caveats) <= set(export.comments)
    # Told the compass is external, nothing is assumed.
    told = export_parameters(
        rotation, firmware="ardupilot", instance=2, reference_parameters={"COMPASS_EXTERN2": 1.0}
    )
    assert told.caveats == ()


def test_an_export_in_the_compass_own_axes_says_what_it_takes_for_the_mounting():
    import magalign as ma

    sim = ma.simulate_array(3000, sensors=2, noise=0.5, rng=0)
    array = ma.fit_array(sim.readings, reference="s1", field=50_000.0)
    intrinsic = array.intrinsics["s2"]
    for firmware, instance, name in (
        ("ardupilot", 1, "COMPASS_ORIENT"),
        ("px4", 0, "CAL_MAG0_ROT"),
    ):
        alone = export_parameters(intrinsic, firmware=firmware, instance=instance)
        assert any(f"Writes {name} = 0" in caveat for caveat in alone.caveats), alone.caveats
        told = export_parameters(
            intrinsic, firmware=firmware, instance=instance, reference_parameters={name: 0}
        )
        assert not any("Writes" in caveat for caveat in told.caveats)
    member = export_parameters(array, firmware="ardupilot", instance=2, sensor="s2")
    assert any("reference s1 as mounted straight" in caveat for caveat in member.caveats)
