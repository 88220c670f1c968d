"""``magalign export CAL.json --format ardupilot|px4``: a parameter file, the verdict, refusals."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magalign import fit_alignment, save
from magalign.autopilots.ardupilot import ArduPilotCompass
from magalign.autopilots.paramfiles import read_parameters, write_parameters
from magalign.autopilots.px4 import PX4Magnetometer
from magalign.autopilots.rotations import listed_rotation
from magalign.cli import main

FIELD_NT = np.array([20_000.0, 1_000.0, 45_000.0])
NOISE_NT = 30.0
"""Per-axis noise of a hobby compass (0.3 mGauss)."""
ROWS = 3000
SOFT = np.array([[1.05, 0.02, 0.0], [0.02, 0.97, 0.01], [0.0, 0.01, 1.0]])
HARD_NT = np.array([1_000.0, -2_000.0, 500.0])
INTERFERENCE_NT_PER_A = np.array([50.0, -30.0, 20.0])

FILE_DIGITS = 1e-6
"""A parameter file holds float32's shortest decimal: about 6e-8 relative, rounded to 1e-6 of
the largest value (a 2 G field's offsets, a unit-scale matrix)."""


def simulated(code: int, extra_degrees, firmware: str, name: str, *, current: bool, seed: int = 0):
    rng = np.random.default_rng(seed)
    mounting = (
        Rotation.from_rotvec(np.deg2rad(extra_degrees)).as_matrix()
        @ listed_rotation(firmware, code).matrix
    )
    body = Rotation.random(ROWS, random_state=seed).inv().apply(FIELD_NT)
    amps = rng.uniform(0.0, 40.0, ROWS)
    disturbed = body - (np.outer(amps, INTERFERENCE_NT_PER_A) if current else 0.0)
    raw = disturbed @ np.linalg.inv(mounting @ SOFT).T - HARD_NT
    fit = fit_alignment(
        body + rng.normal(0, NOISE_NT, body.shape),
        raw + rng.normal(0, NOISE_NT, raw.shape),
        model="affine",
        current=amps if current else None,
        sensor_name=name,
        reference_name="body",
    )
    return fit, raw, amps


def run(capsys, *arguments: str) -> tuple[int, str, str]:
    code = main(list(arguments))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_ardupilot_export_writes_a_parm_that_replays_and_prints_the_verdict(tmp_path, capsys):
    fit, raw, amps = simulated(4, (0.0, 0.0, 2.0), "ardupilot", "compass2", current=True)
    cal = tmp_path / "cal.json"
    save(fit, cal)
    out = tmp_path / "compass2.parm"
    code, stdout, stderr = run(capsys, "export", str(cal), "--format", "ardupilot", "-o", str(out))
    assert code == 0, stderr
    assert re.match(r"compass2 is mounted yaw 180°, plus 2\.0\d*° ± 0\.\d+° about z\n", stdout)
    assert "COMPASS_ORIENT2" in stdout
    text = out.read_text(encoding="utf-8")
    assert "# Written by magalign export from cal.json, for ardupilot compass 2." in text
    assert "taken as uncorrected" in text
    assert "COMPASS_MOTCT,2" in text
    values = read_parameters(out)
    compass = ArduPilotCompass.from_parameters(values, 2)
    assert compass.custom_euler is not None  # 102: CUST_ROT2_* read back
    replayed = compass.correct(raw / 100.0, current=amps) * 100.0
    expected = fit.apply(raw, current=amps)
    scale = np.max(np.linalg.norm(expected, axis=1))
    assert np.max(np.abs(replayed - expected)) < FILE_DIGITS * scale * 10


def test_px4_export_writes_a_params_file_with_the_listed_rotation(tmp_path, capsys):
    fit, raw, amps = simulated(2, (0.0, 0.0, 0.0), "px4", "mag1", current=True)
    cal = tmp_path / "cal.json"
    save(fit, cal)
    out = tmp_path / "mag1.params"
    code, _, stderr = run(capsys, "export", str(cal), "--format", "px4", "-o", str(out))
    assert code == 0, stderr
    assert "\tCAL_MAG1_ROT\t2\t6" in out.read_text(encoding="utf-8")
    values = read_parameters(out)
    assert values["CAL_MAG_COMP_TYP"] == 2
    magnetometer = PX4Magnetometer.from_parameters(values, 1)
    replayed = magnetometer.correct(raw / 1e5, power=amps / 1000.0) * 1e5
    expected = fit.apply(raw, current=amps)
    angle = np.degrees(
        np.arccos(
            np.clip(
                np.sum(expected * replayed, axis=1)
                / np.linalg.norm(expected, axis=1)
                / np.linalg.norm(replayed, axis=1),
                -1,
                1,
            )
        )
    )
    # Snapped to the listed rotation: the noise's turn (hundredths of a degree) dropped.
    assert np.max(angle) < 0.05


def test_the_instance_comes_from_the_option_when_the_name_does_not_say(tmp_path, capsys):
    fit, _, _ = simulated(0, (0, 0, 0), "ardupilot", "front", current=False)
    cal = tmp_path / "cal.json"
    save(fit, cal)
    out = tmp_path / "c.parm"
    code, _, stderr = run(capsys, "export", str(cal), "--format", "ardupilot", "-o", str(out))
    assert code == 2
    assert stderr.count("\n") == 1
    assert "give `--instance` (1, 2, 3)" in stderr
    code, _, stderr = run(
        capsys, "export", str(cal), "--format", "ardupilot", "--instance", "3", "-o", str(out)
    )
    assert code == 0, stderr
    assert "COMPASS_OFS3_X" in read_parameters(out)
    code, _, stderr = run(
        capsys, "export", str(cal), "--format", "ardupilot", "--instance", "4", "-o", str(out),
        "--force",
    )  # fmt: skip
    assert code == 2
    assert "numbers its compasses 1, 2, 3; got --instance 4" in stderr


def test_an_unrepresentable_rotation_exits_2_unless_approximate(tmp_path, capsys):
    fit, _, _ = simulated(0, (0.0, 0.0, 10.0), "px4", "mag0", current=False)
    cal = tmp_path / "cal.json"
    save(fit, cal)
    out = tmp_path / "mag0.params"
    code, _, stderr = run(capsys, "export", str(cal), "--format", "px4", "-o", str(out))
    assert code == 2
    assert stderr.count("\n") == 1
    assert "PX4 cannot hold this rotation" in stderr
    assert stderr.rstrip().endswith("accept it with --approximate.")
    assert not out.exists()
    code, stdout, stderr = run(
        capsys, "export", str(cal), "--format", "px4", "--approximate", "-o", str(out)
    )
    assert code == 0, stderr
    # A 10° turn dropped, and the symmetric factor of the rest: about 10.5° at worst.
    assert re.search(r"approximated: up to 10\.\d+° in direction", stdout)
    assert "# The rotation is approximated by ROTATION_NONE (code 0)" in out.read_text("utf-8")


def test_out_of_bounds_and_counts_exit_2_in_one_line(tmp_path, capsys):
    fit, _, _ = simulated(0, (0, 0, 0), "ardupilot", "compass2", current=False)
    cal = tmp_path / "big.json"
    save(replace(fit, matrix=np.diag([6.1, 1.0, 1.0])), cal)
    out = tmp_path / "c.parm"
    code, _, stderr = run(capsys, "export", str(cal), "--format", "ardupilot", "-o", str(out))
    assert code == 2
    assert stderr.count("\n") == 1
    assert "COMPASS_DIA2_X = 6.1 is outside ArduPilot's 0.2 < value < 5" in stderr
    assert "Traceback" not in stderr
    counts = tmp_path / "counts.json"
    save(replace(fit, unit="counts"), counts)
    code, _, stderr = run(capsys, "export", str(counts), "--format", "ardupilot", "-o", str(out))
    assert code == 2
    assert "in counts, which have no physical scale" in stderr


def test_a_missing_file_exits_2(tmp_path, capsys):
    out = tmp_path / "c.parm"
    code, _, stderr = run(
        capsys, "export", str(tmp_path / "none.json"), "--format", "px4", "-o", str(out)
    )
    assert code == 2
    assert stderr.count("\n") == 1
    assert "none.json" in stderr
    fit, _, _ = simulated(0, (0, 0, 0), "px4", "mag1", current=False)
    cal = tmp_path / "cal.json"
    save(fit, cal)
    code, _, stderr = run(
        capsys, "export", str(cal), "--format", "px4", "--reference-parameters",
        str(tmp_path / "none.params"), "-o", str(out),
    )  # fmt: skip
    assert code == 2
    assert "none.params" in stderr


def test_the_reference_parameters_compose_and_are_named_in_the_comments(tmp_path, capsys):
    fit, raw, _ = simulated(0, (0, 0, 0), "ardupilot", "compass2", current=False)
    fit = replace(fit, reference_name="compass1", matrix=(SOFT + SOFT.T) / 2)
    cal = tmp_path / "cal.json"
    save(fit, cal)
    reference = ArduPilotCompass(instance=1, offsets=np.array([10.0, -5.0, 3.0]))
    params = tmp_path / "in_force.parm"
    write_parameters(params, reference.parameters(), firmware="ardupilot")
    out = tmp_path / "c.parm"
    code, _, stderr = run(
        capsys, "export", str(cal), "--format", "ardupilot", "--reference-parameters",
        str(params), "-o", str(out),
    )  # fmt: skip
    assert code == 0, stderr
    text = out.read_text("utf-8")
    assert "through the reference compass1's own parameters in force (composed)" in text
    assert "# Parameters in force read from in_force.parm." in text
    compass = ArduPilotCompass.from_parameters(read_parameters(out), 2)
    expected = reference.correct(fit.apply(raw) / 100.0) * 100.0
    replayed = compass.correct(raw / 100.0) * 100.0
    scale = np.max(np.linalg.norm(expected, axis=1))
    assert np.max(np.abs(replayed - expected)) < FILE_DIGITS * scale * 10


def test_an_array_needs_its_sensor(tmp_path, capsys):
    from magalign import fit_array

    rng = np.random.default_rng(4)
    body = Rotation.random(2000, random_state=4).inv().apply(FIELD_NT)
    raw = {
        "compass1": body @ np.linalg.inv(SOFT).T + HARD_NT + rng.normal(0, NOISE_NT, body.shape),
        "compass2": body + rng.normal(0, NOISE_NT, body.shape),
    }
    array = fit_array(raw, reference="compass1", field=float(np.linalg.norm(FIELD_NT)))
    cal = tmp_path / "array.json"
    save(array, cal)
    out = tmp_path / "c.parm"
    code, _, stderr = run(capsys, "export", str(cal), "--format", "ardupilot", "-o", str(out))
    assert code == 2
    assert "choose one with `--sensor`" in stderr
    code, _, stderr = run(
        capsys, "export", str(cal), "--format", "ardupilot", "--sensor", "compass1", "-o",
        str(out),
    )  # fmt: skip
    assert code == 0, stderr
    assert "COMPASS_DIA_X" in read_parameters(out)


@pytest.mark.parametrize(
    "flag", ["--format", "--instance", "--reference-parameters", "--approximate"]
)
def test_the_help_names_every_option(capsys, flag):
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    assert flag in capsys.readouterr().out


LOGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "logs"
ARDUPILOT_LOG = LOGS / "ardupilot_copter462_two_compasses.bin"
PX4_LOG = LOGS / "px4_fmuv5_two_mags.ulg"


@pytest.mark.parametrize(
    ("log", "firmware", "names", "module"),
    [
        (ARDUPILOT_LOG, "ardupilot", ("compass1", "compass2"), "pymavlink"),
        (PX4_LOG, "px4", ("mag0", "mag1"), "pyulog"),
    ],
)
def test_a_real_logs_parameters_are_composed(tmp_path, capsys, log, firmware, names, module):
    """The reference's correction in force, read from a real log, is composed: the exported
    compass replays as the reference's firmware correction of magalign's alignment."""
    pytest.importorskip(module)
    if not log.exists():
        pytest.skip(f"{log.name} is not here")
    from magalign.io.logs import read_content

    logged = read_content(log).parameters
    in_force = {name: float(logged.final(name) or 0.0) for name in logged.names}
    fit, raw, _ = simulated(0, (0, 0, 0), firmware, names[1], current=False)
    # Chosen so that the composed map is symmetric: exactly representable by both firmwares.
    reference_model = ArduPilotCompass if firmware == "ardupilot" else PX4Magnetometer
    reference = reference_model.from_parameters(in_force, 1 if firmware == "ardupilot" else 0)
    a_reference = reference.affine()[0]
    fit = replace(fit, reference_name=names[0],
                  matrix=np.linalg.solve(a_reference, (SOFT + SOFT.T) / 2))  # fmt: skip
    cal = tmp_path / "cal.json"
    save(fit, cal)
    out = tmp_path / ("c.parm" if firmware == "ardupilot" else "c.params")
    code, _, stderr = run(
        capsys, "export", str(cal), "--format", firmware, "--reference-parameters", str(log),
        "-o", str(out),
    )  # fmt: skip
    assert code == 0, stderr
    assert f"# Parameters in force read from {log.name}." in out.read_text("utf-8")
    written = read_parameters(out)
    if firmware == "ardupilot":
        compass = ArduPilotCompass.from_parameters({**in_force, **written}, 2)
        expected = reference.correct(fit.apply(raw) / 100.0) * 100.0
        replayed = compass.correct(raw / 100.0) * 100.0
    else:
        compass = PX4Magnetometer.from_parameters({**in_force, **written}, 1)
        expected = reference.correct(fit.apply(raw) / 1e5) * 1e5
        replayed = compass.correct(raw / 1e5) * 1e5
    scale = np.max(np.linalg.norm(expected, axis=1))
    assert np.max(np.abs(replayed - expected)) < FILE_DIGITS * scale * 10
