"""Drone logs read back: synthetic DataFlash logs and ULogs written from arrays (logwriters.py).

What is checked: the arrays come back to the log's quantisation; the raw readings come back from
the corrected ones logged, with parameters that change during the log; the time base (the first
compass's instants, other streams interpolated, never extrapolated, NaN outside counted);
unhealthy samples; units; device ids and names; the errors for damaged or wrong files.
"""

from __future__ import annotations

import datetime as dt
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")
pytest.importorskip("pyulog")

import logwriters as lw
from magalign.autopilots.ardupilot import ArduPilotCompass
from magalign.io.columns import find_sensors
from magalign.io.logs import LogReading, clear_cache, log_field, read_content, read_log
from magalign.io.tables import open_table, open_writer

# DataFlash stores MagX..Z and MOX..Z as int16 mGauss cut toward zero (as the firmware casts
# them), so each logged value is within 1 mGauss of the firmware's float; undoing a soft-iron
# matrix near identity (norm of its inverse under 1.2 here) leaves each raw component within
# (1 + 1) * 1.2 of the truth.
DATAFLASH_RAW_TOLERANCE_MG = 2 * 1.0 * 1.2
# ULog stores float32: 7 significant digits of about 0.5 Gauss.
ULOG_TOLERANCE_G = 1e-6
# The cubic spline's own error on the slow sinusoids below (period 6.3 s, 100 Hz samples:
# (5/384) * A * (omega h)^4 ~ 4e-9 of the amplitude) is far below the int16 cut of the samples
# (under 1 mGauss), which the spline carries over amplified by less than 2 (its Lebesgue
# constant on even knots).
SPLINE_TOLERANCE_MG = 2 * 1.0
# Field at 100 Hz: ten seconds.
RATE_HZ = 100.0
SECONDS = 10.0


def _turn(times: np.ndarray, seed: int) -> np.ndarray:
    """Raw compass readings of a slow turn (mGauss) at ``times`` (s)."""
    angle = times + np.random.default_rng(seed).uniform(0, 1)
    return np.stack(
        [300.0 * np.sin(angle), 300.0 * np.cos(angle), 400.0 + 50.0 * np.sin(0.5 * angle)], axis=1
    )


def _flight(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Raw compass readings of a slow turn (mGauss) at 100 Hz, and their times."""
    times = np.arange(0.0, SECONDS, 1.0 / RATE_HZ)
    return times, _turn(times, seed)


def _ardupilot_log(
    path: Path,
    *,
    layout: str = "instance",
    change_at: float | None = 5.0,
    health2: np.ndarray | None = None,
    gps_status: int = 3,
) -> dict[str, object]:
    """A two-compass DataFlash log with known parameters (compass2: yaw 180, current motor)."""
    times, raw1 = _flight(0)
    raw2 = raw1 @ np.diag([1.02, 0.98, 1.0]).T + 5.0
    current = 10.0 + 5.0 * np.sin(0.3 * times)
    before = {
        "COMPASS_OFS_X": 12.5,
        "COMPASS_OFS_Y": -30.25,
        "COMPASS_OFS_Z": 40.0,
        "COMPASS_DIA_X": 1.05,
        "COMPASS_DIA_Y": 0.97,
        "COMPASS_DIA_Z": 1.01,
        "COMPASS_ODI_X": 0.02,
        "COMPASS_ODI_Y": -0.01,
        "COMPASS_ODI_Z": 0.015,
        "COMPASS_EXTERNAL": 0.0,
        "AHRS_ORIENTATION": 0.0,
        "COMPASS_DEV_ID": 97539.0,
        "COMPASS_OFS2_X": -100.0,
        "COMPASS_OFS2_Y": 50.0,
        "COMPASS_OFS2_Z": 20.0,
        "COMPASS_SCALE2": 1.1,
        "COMPASS_ORIENT2": 4.0,
        "COMPASS_EXTERN2": 1.0,
        "COMPASS_MOTCT": 2.0,
        "COMPASS_MOT2_X": 3.0,
        "COMPASS_MOT2_Y": -2.0,
        "COMPASS_MOT2_Z": 1.0,
        "COMPASS_DEV_ID2": 658945.0,
    }
    changes = [(0.0, name, value) for name, value in before.items()]
    after = dict(before)
    if change_at is not None:
        after.update({"COMPASS_OFS_X": 20.0, "COMPASS_DIA_Y": 1.02})
        changes += [(change_at, "COMPASS_OFS_X", 20.0), (change_at, "COMPASS_DIA_Y", 1.02)]
    log = lw.DataFlashLog(layout=layout)
    stretch = times >= (np.inf if change_at is None else change_at)
    logged = {}
    for instance, raw in ((1, raw1), (2, raw2)):
        field = np.empty_like(raw)
        offsets = np.empty_like(raw)
        motor = np.zeros_like(raw)
        for part, parameters in ((~stretch, before), (stretch, after)):
            if not part.any():
                continue
            model = ArduPilotCompass.from_parameters(parameters, instance)
            field[part] = model.correct(raw[part], current=current[part])
            offsets[part] = model.offsets
            motor[part] = model.motor_offsets(int(part.sum()), current=current[part])
        health = health2 if instance == 2 and health2 is not None else None
        lw.compass_messages(
            log, instance - 1, times, field, offsets=offsets, motor=motor, health=health
        )
        logged[instance] = field
    lw.parameters_messages(log, changes)
    slow = times[::10]
    lw.attitude_messages(log, slow, 10 * np.sin(slow), 5 * np.cos(slow), 20 * slow)
    lw.current_messages(log, times[::10] + 0.05, current[::10])
    lw.throttle_messages(log, slow, 0.5 + 0.1 * np.sin(slow))
    gps_times = np.arange(1.0, 9.0, 0.2)
    lw.gps_messages(
        log,
        gps_times,
        np.full(gps_times.size, 52.4556363),
        np.full(gps_times.size, 10.5585815),
        np.full(gps_times.size, 47.77),
        status=gps_status,
        week=2382,
        milliseconds=200_000_000 + 1000 * gps_times,
    )
    lw.text_messages(
        log,
        [(0.0, "ArduCopter V4.6.2 (1ebd4d99)"), (0.0, "ChibiOS: 88b84600"), (0.0, "CubeOrange x")],
    )
    log.write(path)
    return {"times": times, "raw1": raw1, "raw2": raw2, "current": current, "logged": logged}


@pytest.fixture(autouse=True)
def _fresh_cache() -> None:
    clear_cache()


def test_dataflash_raw_readings_recovered_across_a_parameter_change(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    truth = _ardupilot_log(path)
    result = read_log(path, LogReading(unit="mG"))
    table = result.table
    assert result.raw
    assert result.compass_names == ["compass1", "compass2"]
    np.testing.assert_allclose(table.column("time").to_numpy(), truth["times"], atol=1e-6)
    for name, raw in (("compass1", truth["raw1"]), ("compass2", truth["raw2"])):
        got = np.stack([table.column(f"{name}_{axis}").to_numpy() for axis in "xyz"], axis=1)
        assert np.abs(got - raw).max() <= DATAFLASH_RAW_TOLERANCE_MG, name
    assert any("parameters changed during the log" in note for note in result.notes)


def test_dataflash_raw_readings_carry_no_bias_from_the_int16_cut(tmp_path: Path) -> None:
    # MAG's whole mGauss are cut toward zero: taken as they are, each component is half a
    # unit too small in magnitude. The reader takes the middle of each interval instead.
    path = tmp_path / "flight.bin"
    truth = _ardupilot_log(path)
    table = read_log(path, LogReading(unit="mG")).table
    for name, raw in (("compass1", truth["raw1"]), ("compass2", truth["raw2"])):
        got = np.stack([table.column(f"{name}_{axis}").to_numpy() for axis in "xyz"], axis=1)
        error = got - raw
        # The cut's error is uniform over one unit: its mean over n samples scatters by
        # 0.29 / sqrt(n) mGauss; 5 of those bound it, far below the 0.5 of a biased reading.
        bound = 5 * 0.29 / np.sqrt(len(error))
        assert np.abs(error.mean(axis=0)).max() < max(bound, 0.1), name


def test_dataflash_as_logged_values_are_the_logged_ones(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    truth = _ardupilot_log(path)
    table = read_log(path, LogReading(as_logged=True, unit="mG")).table
    logged = truth["logged"]
    got = np.stack([table.column(f"compass2_{axis}").to_numpy() for axis in "xyz"], axis=1)
    assert np.abs(got - logged[2]).max() < 1.0  # the int16 cut toward zero
    assert not read_log(path, LogReading(as_logged=True)).raw


def test_units_convert_from_milligauss(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    _ardupilot_log(path)
    in_mg = read_log(path, LogReading(unit="mG")).table.column("compass1_x").to_numpy()
    in_nt = read_log(path).table.column("compass1_x").to_numpy()
    in_ut = read_log(path, LogReading(unit="uT")).table.column("compass1_x").to_numpy()
    np.testing.assert_allclose(in_nt, in_mg * 100.0, rtol=1e-12)
    np.testing.assert_allclose(in_ut, in_mg * 0.1, rtol=1e-12)


def test_counts_refused_for_a_log(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    _ardupilot_log(path, change_at=None)
    with pytest.raises(ValueError, match=r"physical unit .* not counts\.$"):
        read_log(path, LogReading(unit="counts"))


def test_columns_in_order_and_only_the_compasses_are_sensors(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    _ardupilot_log(path)
    names = read_log(path).table.column_names
    expected = ["time"]
    expected += [f"compass{n}_{axis}" for n in (1, 2) for axis in "xyz"]
    expected += ["current", "throttle", "roll", "pitch", "yaw", "q0", "q1", "q2", "q3"]
    expected += ["latitude", "longitude", "altitude", "compass1_health", "compass2_health"]
    assert names == expected
    assert list(find_sensors(names)) == ["compass1", "compass2"]


def test_time_base_interpolates_and_counts_rows_outside(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    truth = _ardupilot_log(path, change_at=None)
    result = read_log(path, LogReading(unit="mG"))
    table = result.table
    base = table.column("time").to_numpy()
    # Current was logged from 0.05 s every 0.1 s: rows before its first sample are NaN.
    current = table.column("current").to_numpy()
    outside = (base < 0.05) | (base > truth["times"][::10][-1] + 0.05)
    assert np.isnan(current[outside]).all()
    assert np.isfinite(current[~outside]).all()
    assert result.streams["current"].rows_outside == int(outside.sum())
    inside = ~outside
    # Each sample logged 0.05 s after the instant of its value.
    expected = 10.0 + 5.0 * np.sin(0.3 * (base[inside] - 0.05))
    # Straight lines between 0.1 s samples of a 0.3 rad/s sinusoid: (0.1*0.3)^2/8 * 5 A.
    assert np.abs(current[inside] - expected).max() <= 5.0 * (0.03**2) / 8 + 1e-6
    # GPS from 1 s to 8.8 s.
    gps = result.streams["gps"]
    assert gps.rows_outside == int(np.count_nonzero((base < 1.0) | (base > 8.8 + 1e-9)))
    assert result.streams["compass1"].rows_outside == 0


def test_second_compass_resampled_onto_the_first(tmp_path: Path) -> None:
    """compass2 logged 3 ms after compass1: the spline gives it at compass1's instants."""
    times = np.arange(0.0, 5.0, 0.01)
    values = np.stack([300 * np.sin(times), 300 * np.cos(times), 400 + 0 * times], axis=1)
    log = lw.DataFlashLog()
    lw.compass_messages(log, 0, times, values)
    later = times + 0.003
    lw.compass_messages(
        log, 1, later, np.stack([300 * np.sin(later), 300 * np.cos(later), 400 + 0 * later], 1)
    )
    path = tmp_path / "two.bin"
    log.write(path)
    result = read_log(path, LogReading(as_logged=True, unit="mG"))
    got = np.stack([result.table.column(f"compass2_{a}").to_numpy() for a in "xyz"], axis=1)
    assert np.isnan(got[0]).all()  # before compass2's first sample: never extrapolated
    assert result.streams["compass2"].rows_outside == 1
    assert np.abs(got[1:] - values[1:]).max() <= SPLINE_TOLERANCE_MG
    # Exactly the not-a-knot spline through the logged samples, computed here independently.
    from scipy.interpolate import CubicSpline

    logged = np.trunc(np.stack([300 * np.sin(later), 300 * np.cos(later), 400 + 0 * later], 1))
    stamps = np.round(later * 1e6) / 1e6
    base = result.table.column("time").to_numpy()
    expected = CubicSpline(stamps, logged, bc_type="not-a-knot")(base[1:])
    np.testing.assert_allclose(got[1:], expected, rtol=0, atol=1e-9)


def test_unhealthy_samples_are_missing_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    health = np.ones(int(SECONDS * RATE_HZ))
    health[100:110] = 0
    _ardupilot_log(path, change_at=None, health2=health)
    result = read_log(path)
    column = result.table.column("compass2_x").to_numpy()
    assert np.isnan(column[100:110]).all()
    assert np.isfinite(np.delete(column, range(100, 110))).all()
    assert result.streams["compass2"].samples_unhealthy == 10
    assert result.streams["compass2"].rows_unhealthy == 10
    assert (result.table.column("compass2_health").to_numpy()[100:110] == 0).all()


def test_old_layout_mag_mag2(tmp_path: Path) -> None:
    path = tmp_path / "old.bin"
    truth = _ardupilot_log(path, layout="old", change_at=None)
    content = read_content(path)
    assert [c.name for c in content.compasses] == ["compass1", "compass2"]
    assert [c.source for c in content.compasses] == ["MAG", "MAG2"]
    table = read_log(path, LogReading(unit="mG")).table
    got = np.stack([table.column(f"compass2_{a}").to_numpy() for a in "xyz"], axis=1)
    assert np.abs(got - truth["raw2"]).max() <= DATAFLASH_RAW_TOLERANCE_MG


def test_dataflash_details(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    _ardupilot_log(path)
    content = read_content(path)
    assert content.firmware == "ArduPilot"
    assert content.version_number == (4, 6, 2)
    assert content.board == "CubeOrange"
    assert [c.device_id for c in content.compasses] == [97539, 658945]
    assert content.parameters.changed("COMPASS_OFS_X")
    assert content.parameters.at("COMPASS_OFS_X", 4.9) == 12.5
    assert content.parameters.at("COMPASS_OFS_X", 5.1) == 20.0
    table = read_log(path).table
    # Attitude: yaw 20 deg/s logged every 0.1 s; slerp between samples.
    base = table.column("time").to_numpy()
    yaw = table.column("yaw").to_numpy()
    finite = np.isfinite(yaw)
    wrapped = (20 * base[finite] + 180) % 360 - 180
    assert np.abs((yaw[finite] - wrapped + 180) % 360 - 180).max() < 0.05


def test_throttle_from_rcou_when_no_ctun(tmp_path: Path) -> None:
    times = np.arange(0.0, 2.0, 0.01)
    log = lw.DataFlashLog()
    lw.compass_messages(log, 0, times, np.ones((times.size, 3)) * 300)
    lw.rcou_messages(log, times, np.full(times.size, 1600))
    path = tmp_path / "rcou.bin"
    log.write(path)
    result = read_log(path, LogReading(as_logged=True))
    np.testing.assert_allclose(result.table.column("throttle").to_numpy(), 0.6)
    assert result.streams["throttle"].source == "RCOU C1-C4 mean"
    assert any("RCOU" in note for note in result.notes)


def test_log_field_from_the_first_fix(tmp_path: Path) -> None:
    pytest.importorskip("ppigrf")
    path = tmp_path / "flight.bin"
    _ardupilot_log(path, change_at=None)
    fix = log_field(path)
    assert fix is not None
    # GPS week 2382, 200,000 s into it: 2025-08-27 07:33 UTC (GPS epoch 1980-01-06, minus 18 s).
    expected = dt.date(1980, 1, 6) + dt.timedelta(weeks=2382, seconds=200_001 - 18)
    assert fix.date == expected
    assert fix.latitude == pytest.approx(52.4556363, abs=1e-7)
    assert 40_000 < fix.magnitude_nt < 60_000
    no_fix = tmp_path / "nofix.bin"
    _ardupilot_log(no_fix, change_at=None, gps_status=1)
    assert log_field(no_fix) is None


def test_table_is_kept_until_the_file_changes(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    _ardupilot_log(path, change_at=None)
    first = read_log(path)
    assert read_log(path) is first
    os.utime(path, ns=(1, 1))
    assert read_log(path) is not first


def test_open_table_reads_a_log_in_batches(tmp_path: Path) -> None:
    path = tmp_path / "flight.bin"
    _ardupilot_log(path, change_at=None)
    with open_table(path, batch_rows=300) as table:
        assert table.format == "log"
        rows = [batch.num_rows for batch in table.batches(["time", "compass1_x"])]
    assert rows == [300, 300, 300, 100]


@pytest.mark.parametrize(
    ("option", "value"), [("skip_rows", 1), ("delimiter", ";"), ("encoding", "cp1252")]
)
def test_csv_options_refused_with_a_log(tmp_path: Path, option: str, value: object) -> None:
    path = tmp_path / "flight.bin"
    _ardupilot_log(path, change_at=None)
    with pytest.raises(
        ValueError, match=rf"^`{option}` applies to CSV files only; .* is a drone log\.$"
    ):
        open_table(path, **{option: value})


def test_damaged_and_misnamed_logs_refused(tmp_path: Path) -> None:
    text = tmp_path / "text.bin"
    text.write_text("time,x\n1,2\n")
    with pytest.raises(ValueError, match=r"is not an ArduPilot DataFlash log"):
        read_log(text)
    flight = tmp_path / "flight.bin"
    _ardupilot_log(flight, change_at=None)
    misnamed = tmp_path / "flight.ulg"
    misnamed.write_bytes(flight.read_bytes())
    with pytest.raises(ValueError, match=r"not a PX4 ULog file.*name it \.bin"):
        read_log(misnamed)
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=r"is empty\.$"):
        read_log(empty)


def test_log_without_a_compass_refused(tmp_path: Path) -> None:
    log = lw.DataFlashLog()
    lw.current_messages(log, np.arange(0.0, 1.0, 0.1), np.ones(10))
    path = tmp_path / "nomag.bin"
    log.write(path)
    with pytest.raises(ValueError, match=r"holds no compass: no MAG message"):
        read_log(path)


def test_log_output_refused(tmp_path: Path) -> None:
    import pyarrow as pa

    with pytest.raises(ValueError, match=r"named as a drone log, which magalign reads but does"):
        open_writer(tmp_path / "out.bin", pa.schema([("x", pa.float64())]))


# -- ULog -------------------------------------------------------------------------------------


def _ulog(
    path: Path, *, release: int, ids: tuple[int, int] = (592905, 589858), new_gps: bool = False
) -> dict[str, np.ndarray]:
    """A ULog with two sensor_mag instances; instance 0 carries CAL_MAG1's device id."""
    times, raw = _flight(1)
    raw_g = raw / 1000.0
    raw2 = raw_g * 1.01 + 0.01
    ulog = lw.ULogFile()
    ulog.info = {
        "ver_sw_release": ("uint32_t", release),
        "ver_hw": ("char", "PX4_FMU_V5"),
        "ver_sw": ("char", "2e8918da66af37922ededee1cc2d2efffec4cfb2"),
    }
    ulog.parameters = {
        "CAL_MAG0_ID": 589858,
        "CAL_MAG1_ID": 592905,
        "CAL_MAG0_XOFF": 0.05,
        "CAL_MAG0_YOFF": -0.02,
        "CAL_MAG0_ZOFF": 0.01,
        "CAL_MAG0_XSCALE": 1.02,
        "CAL_MAG0_YSCALE": 0.99,
        "CAL_MAG0_ZSCALE": 1.0,
        "CAL_MAG1_XOFF": 0.1,
        "CAL_MAG1_YOFF": 0.2,
        "CAL_MAG1_ZOFF": -0.1,
        "CAL_MAG1_XSCALE": 1.0,
        "CAL_MAG1_YSCALE": 1.0,
        "CAL_MAG1_ZSCALE": 1.0,
        "CAL_MAG0_ROT": -1,
        "CAL_MAG1_ROT": 0,
        "SENS_BOARD_ROT": 0,
    }
    # At 6 s of the samples' times, which start 1 s into the log.
    ulog.changes = [(7.0, "CAL_MAG1_XOFF", 0.3)]
    start = 1_000_000
    stamps = (start + times * 1e6).astype(np.int64)
    logged = {}
    for instance, values, device in ((0, raw2, ids[0]), (1, raw_g, ids[1])):
        if release < 0x010C0000:  # v1.11 and older: the driver's (raw - offset) * scale
            index = 1 if device == 592905 else 0
            x_off = np.where(times >= 6.0, 0.3, 0.1) if index == 1 else 0.05
            offsets = np.stack(
                [
                    np.broadcast_to(value, times.shape)
                    for value in (
                        x_off,
                        ulog.parameters[f"CAL_MAG{index}_YOFF"],
                        ulog.parameters[f"CAL_MAG{index}_ZOFF"],
                    )
                ],
                axis=1,
            )
            scales = np.array([ulog.parameters[f"CAL_MAG{index}_{a}SCALE"] for a in "XYZ"])
            values = (values - offsets) * scales
        logged[instance] = values
        ulog.add(
            "sensor_mag",
            instance,
            {
                "timestamp": stamps + 500 + instance,
                "timestamp_sample": stamps + instance * 2000,
                "device_id": np.full(times.size, device),
                "x": values[:, 0],
                "y": values[:, 1],
                "z": values[:, 2],
                "temperature": np.full(times.size, 31.5 + instance),
            },
        )
    quaternion_times = stamps[::5]
    half = 0.5 * np.deg2rad(30.0) * np.ones(quaternion_times.size)
    ulog.add(
        "vehicle_attitude",
        0,
        {
            "timestamp": quaternion_times,
            "timestamp_sample": quaternion_times,
            "q[0]": np.cos(half),
            "q[1]": np.zeros(half.size),
            "q[2]": np.zeros(half.size),
            "q[3]": np.sin(half),
        },
    )
    ulog.add("battery_status", 0, {"timestamp": stamps[::10], "current_a": np.full(100, 7.5)})
    gps_stamps = stamps[100::20]
    utc = 1_756_800_000_000_000 + (gps_stamps - gps_stamps[0])
    if new_gps:
        ulog.add(
            "sensor_gps",
            0,
            {
                "timestamp": gps_stamps,
                "time_utc_usec": utc,
                "latitude_deg": np.full(gps_stamps.size, 63.4170583),
                "longitude_deg": np.full(gps_stamps.size, 10.4082153),
                "altitude_msl_m": np.full(gps_stamps.size, 66.1),
                "fix_type": np.full(gps_stamps.size, 3),
            },
        )
    else:
        ulog.add(
            "vehicle_gps_position",
            0,
            {
                "timestamp": gps_stamps,
                "time_utc_usec": utc,
                "lat": np.full(gps_stamps.size, 634170583),
                "lon": np.full(gps_stamps.size, 104082153),
                "alt": np.full(gps_stamps.size, 66100),
                "fix_type": np.full(gps_stamps.size, 3),
            },
        )
    ulog.write(path, start_us=start)
    return {"times": times, "raw_g": raw_g, "raw2": raw2, "logged0": logged[0]}


V1_13 = 0x010D0200
V1_11 = 0x010B0200


def test_ulog_names_follow_cal_mag_ids_not_instances(tmp_path: Path) -> None:
    path = tmp_path / "flight.ulg"
    truth = _ulog(path, release=V1_13)
    content = read_content(path)
    assert content.firmware == "PX4"
    assert content.version_number == (1, 13, 2)
    assert content.sensor_raw
    by_name = {c.name: c for c in content.compasses}
    assert by_name["mag1"].instance == 0
    assert by_name["mag1"].device_id == 592905
    assert by_name["mag0"].instance == 1
    assert by_name["mag0"].device_id == 589858
    result = read_log(path, LogReading(unit="G"))
    table = result.table
    # mag0 (instance 1, sampled first) is the base: its own timestamp_sample.
    np.testing.assert_allclose(table.column("time").to_numpy(), 1.002 + truth["times"], atol=1e-6)
    got = np.stack([table.column(f"mag0_{a}").to_numpy() for a in "xyz"], axis=1)
    assert np.abs(got - truth["raw_g"]).max() <= ULOG_TOLERANCE_G
    assert result.raw
    assert not any("undone" in note for note in result.notes)
    assert list(find_sensors(table.column_names)) == ["mag0", "mag1"]
    np.testing.assert_allclose(table.column("mag0_temperature").to_numpy(), 32.5)
    yaw = table.column("yaw").to_numpy()
    assert np.nanmax(np.abs(yaw - 30.0)) < 1e-4
    np.testing.assert_allclose(
        np.nanmax(np.abs(table.column("latitude").to_numpy() - 63.4170583)), 0, atol=1e-7
    )


def test_ulog_float_degrees_of_sensor_gps(tmp_path: Path) -> None:
    path = tmp_path / "flight.ulg"
    _ulog(path, release=V1_13, new_gps=True)
    gps = read_content(path).gps
    assert gps is not None
    assert gps.source == "sensor_gps"
    np.testing.assert_allclose(gps.latitude, 63.4170583)
    np.testing.assert_allclose(gps.altitude, 66.1)


def test_ulog_unmatched_device_id_is_said(tmp_path: Path) -> None:
    path = tmp_path / "flight.ulg"
    _ulog(path, release=V1_13, ids=(123456, 589858))
    content = read_content(path)
    assert sorted(c.name for c in content.compasses) == ["mag0", "mag1"]
    assert any("device id 123456): no CAL_MAGn_ID matches" in note for note in content.notes)


def test_ulog_v1_11_driver_correction_undone(tmp_path: Path) -> None:
    path = tmp_path / "old.ulg"
    truth = _ulog(path, release=V1_11)
    content = read_content(path)
    assert not content.sensor_raw
    result = read_log(path, LogReading(unit="G"))
    table = result.table
    got = np.stack([table.column(f"mag0_{a}").to_numpy() for a in "xyz"], axis=1)
    assert np.abs(got - truth["raw_g"]).max() <= ULOG_TOLERANCE_G
    logged = read_log(path, LogReading(unit="G", as_logged=True)).table
    got = np.stack([logged.column(f"mag0_{a}").to_numpy() for a in "xyz"], axis=1)
    assert np.abs(got - truth["raw_g"]).max() > 0.01  # the logged ones carry the offsets
    # mag1's offset changed at 6 s: raw on both sides (mag1 is instance 0, resampled).
    got = np.stack([table.column(f"mag1_{a}").to_numpy() for a in "xyz"], axis=1)
    finite = np.isfinite(got).all(axis=1)
    # Resampled 2 ms later by the spline: (5/384) * 0.3 G * (0.01 rad)^4, and float32.
    base = table.column("time").to_numpy()[finite]
    expected = _turn(base - 1.0, 1) / 1000.0 * 1.01 + 0.01
    assert np.abs(got[finite] - expected).max() <= 10 * ULOG_TOLERANCE_G


def test_damage_inside_a_dataflash_log_is_skipped_and_said(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "flight.bin"
    _ardupilot_log(path, change_at=None)
    data = path.read_bytes()
    middle = len(data) // 2
    damaged = tmp_path / "damaged.bin"
    damaged.write_bytes(data[:middle] + bytes(500) + data[middle + 500 :])
    capfd.readouterr()
    result = read_log(damaged)
    printed = capfd.readouterr()
    assert printed.out == ""
    assert printed.err == ""
    assert any("pymavlink skipped damaged data" in note for note in result.notes)
    whole = read_log(path).table.num_rows
    assert 0 < result.table.num_rows < whole


def test_damaged_ulog_without_its_magnetometers_refused(tmp_path: Path) -> None:
    path = tmp_path / "flight.ulg"
    _ulog(path, release=V1_13)
    data = path.read_bytes()
    damaged = tmp_path / "damaged.ulg"
    damaged.write_bytes(data[:400] + bytes(len(data) - 400))
    # pyulog 1.3 skips the damage and says so; older ones stop at it (pymavlink's wording).
    damaged = r"is damaged: pyulog skipped damaged data|holds no magn|not a readable ULog file"
    with pytest.raises(ValueError, match=damaged):
        read_log(damaged)


def test_raw_refused_without_the_calibration_parameters(tmp_path: Path) -> None:
    times = np.arange(0.0, 1.0, 0.01)
    log = lw.DataFlashLog()
    lw.compass_messages(log, 0, times, np.full((times.size, 3), 300.0))
    path = tmp_path / "noparm.bin"
    log.write(path)
    with pytest.raises(ValueError, match=r"logs no COMPASS_OFS_X .* read the values as logged"):
        read_log(path)
    assert read_log(path, LogReading(as_logged=True)).table.num_rows == times.size
    ulog = tmp_path / "old.ulg"
    _ulog(ulog, release=V1_11, ids=(123456, 589858))
    with pytest.raises(ValueError, match=r"matches no CAL_MAGn_ID, so the calibration"):
        read_log(ulog)


def test_every_reader_takes_a_log(tmp_path: Path) -> None:
    """FileSource counts the rows outside compass2's span as skipped; units follow each reader."""
    from magalign.io.delayed import sampling_rate
    from magalign.io.files import sensor_source
    from magalign.io.recording import read_sensors
    from magalign.io.survey import survey

    times = np.arange(0.0, 5.0, 0.01)
    values = np.stack([300 * np.sin(times), 300 * np.cos(times), 400 + 0 * times], axis=1)
    log = lw.DataFlashLog()
    lw.compass_messages(log, 0, times, values)
    lw.compass_messages(log, 1, times[5:-5], values[5:-5])
    path = tmp_path / "two.bin"
    log.write(path)
    as_logged = LogReading(as_logged=True)
    with sensor_source(
        path, {"reference": "compass1", "sensor": "compass2"}, log=as_logged
    ) as source:
        used = sum(chunk.rows for chunk in source.chunks(100))
    assert source.rows_skipped == 10
    assert used == times.size - 10
    recording = read_sensors(path, unit="uT", log=as_logged)
    # Read in uT, returned in nT: the values as logged, 100 nT a mGauss.
    np.testing.assert_allclose(recording.sensors["compass1"], np.trunc(values) * 100.0)
    summary = survey(path, unit="mG", log=as_logged)
    magnitude = np.linalg.norm(np.trunc(values), axis=1).mean()
    assert summary.sensors[0].magnitude_mean == pytest.approx(magnitude, rel=1e-12)
    assert sampling_rate(path, "time", log=as_logged) == pytest.approx(100.0)
