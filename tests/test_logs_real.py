"""The small real logs of ``shared/data/logs/`` (see its SOURCES.md) read as their files say.

What must hold whatever a flight was: every magnetometer found and named as the firmware numbers
its parameters, the device ids the parameters and topics hold, the parameters in force, the
logged rates, and ``magalign info`` working on each. Skipped where the folder is absent.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from magalign.cli.main import main
from magalign.io.columns import find_sensors
from magalign.io.logs import LogReading, clear_cache, read_content, read_log

pytest.importorskip("pymavlink")
pytest.importorskip("pyulog")

LOGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "logs"
ARDUPILOT = LOGS / "ardupilot_copter462_two_compasses.bin"
CUBEORANGE = LOGS / "px4_cubeorange_two_mags.ulg"
FMUV5 = LOGS / "px4_fmuv5_two_mags.ulg"

# The rates SOURCES.md gives: 1 Hz (CubeOrange), 1.1 Hz (FMUv5), and ArduPilot's MAG at 10 Hz
# (its logging rate of compasses in a log cut after four samples); a tenth either way covers a
# scheduler's jitter over so few samples.
RATE_TOLERANCE = 0.1


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path.name} is not in shared/data/logs (see its SOURCES.md)")
    return path


@pytest.fixture(autouse=True)
def _fresh_cache() -> None:
    clear_cache()


def test_ardupilot_compasses_ids_and_parameters() -> None:
    content = read_content(_need(ARDUPILOT))
    assert content.firmware == "ArduPilot"
    assert content.version.startswith("ArduCopter V4.6.2")
    assert [c.name for c in content.compasses] == ["compass1", "compass2"]
    assert [c.device_id for c in content.compasses] == [592905, 658945]
    assert [c.times.size for c in content.compasses] == [4, 4]
    assert content.parameters.initial("COMPASS_OFS_X") == pytest.approx(-267.3113708496094)
    assert content.parameters.initial("COMPASS_DIA2_X") == pytest.approx(1.022977352142334)
    assert content.parameters.initial("AHRS_ORIENTATION") == 0.0
    result = read_log(ARDUPILOT)
    for name in ("compass1", "compass2"):
        assert result.streams[name].rate_hz == pytest.approx(10.0, rel=RATE_TOLERANCE)
    assert list(find_sensors(result.table.column_names)) == ["compass1", "compass2"]


def test_ardupilot_raw_is_logged_minus_offsets_for_an_external_unrotated_compass() -> None:
    """compass1: external, COMPASS_ORIENT 0, diagonals 1, no scale or motor term: raw = B - o.

    B is the logged whole mGauss cut toward zero, taken at the middle of its interval.
    """
    path = _need(ARDUPILOT)
    raw = read_log(path, LogReading(unit="mG")).table
    logged = read_log(path, LogReading(unit="mG", as_logged=True)).table
    offsets = np.array([-267.3113708496094, 119.08096313476562, -204.83628845214844])
    for index, axis in enumerate("xyz"):
        as_logged = logged.column(f"compass1_{axis}").to_numpy()
        difference = as_logged - raw.column(f"compass1_{axis}").to_numpy()
        middle = -0.5 * np.sign(as_logged)  # the cut's half unit, put back on the raw side
        np.testing.assert_allclose(difference, offsets[index] + middle, rtol=0, atol=1e-4)


@pytest.mark.parametrize(
    ("path", "ids", "rate", "raw"),
    [
        (CUBEORANGE, {"mag0": 589858, "mag1": 592905}, 1.0, False),
        (FMUV5, {"mag0": 396825, "mag1": 396809}, 1.1, True),
    ],
)
def test_px4_magnetometers_named_by_their_calibration(
    path: Path, ids: dict[str, int], rate: float, raw: bool
) -> None:
    content = read_content(_need(path))
    assert content.firmware == "PX4"
    assert {c.name: c.device_id for c in content.compasses} == ids
    for compass in content.compasses:
        index = int(compass.name[3:])
        assert content.parameters.initial(f"CAL_MAG{index}_ID") == compass.device_id
    assert content.sensor_raw is raw
    result = read_log(path)
    for name in ids:
        assert result.streams[name].rate_hz == pytest.approx(rate, rel=RATE_TOLERANCE)
    assert list(find_sensors(result.table.column_names)) == list(ids)


def test_fmuv5_raw_and_as_logged_coincide() -> None:
    path = _need(FMUV5)
    raw = read_log(path).table
    logged = read_log(path, LogReading(as_logged=True)).table
    assert raw.column_names == logged.column_names
    for name in raw.column_names:
        np.testing.assert_array_equal(raw.column(name).to_numpy(), logged.column(name).to_numpy())


@pytest.mark.parametrize("path", [ARDUPILOT, CUBEORANGE, FMUV5], ids=lambda p: p.name)
def test_info_on_each_real_log(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(_need(path))]) == 0
    text = capsys.readouterr().out
    assert "log," in text.splitlines()[0]
    assert main(["info", str(path), "--output", "json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["type"] == "log"
    assert len(document["compasses"]) == 2
    for compass in document["compasses"]:
        assert compass["device_id"] is not None
        assert str(compass["device_id"]) in compass["device"]
        assert compass["parameters"]
