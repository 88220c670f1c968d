"""Parameter files: the forms the ground stations' loaders accept, float32 round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from magalign.autopilots.paramfiles import format_value, px4_type, read_parameters, write_parameters


def test_ardupilot_parm(tmp_path: Path) -> None:
    path = tmp_path / "compass.parm"
    values = {"COMPASS_OFS_X": 12.345678, "COMPASS_DIA_X": 1.0, "COMPASS_DEV_ID": 592905.0}
    write_parameters(path, values, firmware="ardupilot", comments=["fitted by magalign", "two"])
    lines = path.read_text().splitlines()
    assert lines[:2] == ["# fitted by magalign", "# two"]
    assert lines[2:] == ["COMPASS_OFS_X,12.345678", "COMPASS_DIA_X,1", "COMPASS_DEV_ID,592905"]
    # Each value here is the shortest decimal of its float32, so it reads back unchanged.
    assert read_parameters(path) == values


def test_parm_is_read_by_mavproxy_loader(tmp_path: Path) -> None:
    mavparm = pytest.importorskip("pymavlink.mavparm")
    path = tmp_path / "compass.parm"
    values = {"COMPASS_OFS2_Y": -101.25, "COMPASS_ODI2_Z": -0.0123}
    write_parameters(path, values, firmware="ardupilot", comments=["a comment"])
    loaded = mavparm.MAVParmDict()
    assert loaded.load(str(path), mav=None)
    assert set(loaded) == set(values)
    for key, value in values.items():
        assert np.float32(loaded[key]) == np.float32(value)


def test_px4_params(tmp_path: Path) -> None:
    path = tmp_path / "mag.params"
    values = {"CAL_MAG0_ID": 396825.0, "CAL_MAG0_XOFF": 0.0512, "CAL_MAG0_ROT": 6.0}
    write_parameters(path, values, firmware="px4", comments=["fit"])
    lines = path.read_text().splitlines()
    assert lines[0] == "# Onboard parameters for Vehicle 1"
    assert "# Vehicle-Id Component-Id Name Value Type" in lines
    data = [line.split("\t") for line in lines if not line.startswith("#")]
    assert data == [
        ["1", "1", "CAL_MAG0_ID", "396825", "6"],
        ["1", "1", "CAL_MAG0_XOFF", "0.0512", "9"],
        ["1", "1", "CAL_MAG0_ROT", "6", "6"],
    ]
    assert read_parameters(path) == {
        "CAL_MAG0_ID": 396825.0,
        "CAL_MAG0_XOFF": 0.0512,
        "CAL_MAG0_ROT": 6.0,
    }


def test_values_round_trip_float32(tmp_path: Path) -> None:
    rng = np.random.default_rng(41)
    values = {f"P{i}": float(v) for i, v in enumerate(rng.normal(scale=10.0, size=200))}
    values["TINY"] = 1.2345e-9
    values["BIG"] = 3.0e20
    for firmware in ("ardupilot", "px4"):
        path = tmp_path / f"values.{firmware}"
        write_parameters(path, values, firmware=firmware)
        data = [line for line in path.read_text().splitlines() if not line.startswith("#")]
        written = [
            line.replace(",", "\t").split("\t")[-1 if firmware == "ardupilot" else -2]
            for line in data
        ]
        assert not any("e" in value.lower() for value in written)
        back = read_parameters(path)
        for key, value in values.items():
            assert np.float32(back[key]) == np.float32(value), key


def test_output_contract(tmp_path: Path) -> None:
    path = tmp_path / "x.parm"
    write_parameters(path, {"A": 1.0}, firmware="ardupilot")
    with pytest.raises(ValueError, match="force"):
        write_parameters(path, {"A": 2.0}, firmware="ardupilot")
    write_parameters(path, {"A": 2.0}, firmware="ardupilot", force=True)
    assert read_parameters(path) == {"A": 2.0}
    assert not list(tmp_path.glob(".*partial"))


def test_refusals(tmp_path: Path) -> None:
    path = tmp_path / "bad.params"
    with pytest.raises(ValueError, match="whole number"):
        write_parameters(path, {"CAL_MAG0_ROT": 1.5}, firmware="px4")
    with pytest.raises(ValueError, match="finite"):
        write_parameters(path, {"X": float("nan")}, firmware="px4")
    with pytest.raises(ValueError, match="parameter name"):
        write_parameters(path, {"NAME WITH SPACE": 1.0}, firmware="ardupilot")
    with pytest.raises(ValueError, match="float32"):
        write_parameters(path, {"COMPASS_DEV_ID": float(2**24 + 1)}, firmware="ardupilot")
    assert not path.exists()


def test_read_errors_name_the_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.parm"
    path.write_text("# header\nA,1\nB 2 3\n")
    with pytest.raises(ValueError, match=r"line 3: expected NAME,VALUE"):
        read_parameters(path)
    path.write_text("A,1\nB,x\n")
    with pytest.raises(ValueError, match=r"line 2: the value of B"):
        read_parameters(path)
    path.write_text("A,1\nA,2\n")
    with pytest.raises(ValueError, match=r"line 2: A is given again"):
        read_parameters(path)
    path.write_text("A 1 # inline, as MAVProxy allows\nB\t0x10\n")
    assert read_parameters(path) == {"A": 1.0, "B": 16.0}
    with pytest.raises(ValueError, match="Cannot read"):
        read_parameters(tmp_path / "missing.parm")


def test_types() -> None:
    assert px4_type("CAL_MAG3_PRIO") == "INT32"
    assert px4_type("CAL_MAG_COMP_TYP") == "INT32"
    assert px4_type("SENS_BOARD_ROT") == "INT32"
    assert px4_type("SENS_BOARD_X_OFF") == "REAL32"
    assert px4_type("CAL_MAG0_XCOMP") == "REAL32"
    assert format_value(-0.0) == "0"
    assert format_value(0.1) == "0.1"
