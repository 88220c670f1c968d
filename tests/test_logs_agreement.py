"""Naming the compass at fault in a log: three compasses pairwise, two against the attitude."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flight import PLACE, SimulatedCompass, fly, soft_iron, turned
from logwriters import DataFlashLog, compass_messages, parameters_messages
from magalign.cli import main
from magalign.io.logs import clear_cache
from magalign.io.logs.agreement import compass_agreement
from magalign.io.logs.simulated import write_flight_dataflash

pytest.importorskip("pymavlink")

NT_PER_MG = 100.0


@pytest.fixture(autouse=True)
def _fresh_cache() -> None:
    clear_cache()


def _calibrated(name: str, mounting: np.ndarray) -> SimulatedCompass:
    # Compasses whose parameters in force are their truth, but for the mounting below.
    return SimulatedCompass(name, mounting=mounting, noise=20.0)


def _write(path: Path, flight, parameters: dict[str, float]) -> None:
    write_flight_dataflash(path, flight, parameters, place=PLACE, utc="2025-09-01T10:00:00")


def _parameters(count: int) -> dict[str, float]:
    parameters = {"COMPASS_EXTERNAL": 1.0, "COMPASS_EXTERN2": 1.0, "COMPASS_EXTERN3": 1.0}
    for suffix in ("", "2", "3")[:count]:
        parameters[f"COMPASS_ORIENT{suffix}"] = 0.0
        for axis in "XYZ":
            parameters[f"COMPASS_OFS{suffix}_{axis}"] = 0.0
    return parameters


def test_three_compasses_name_the_one_mounted_off_its_setting(tmp_path, capsys):
    # compass3 is turned 12° in yaw while COMPASS_ORIENT3 says it is straight.
    compasses = [
        _calibrated("compass1", np.eye(3)),
        _calibrated("compass2", np.eye(3)),
        _calibrated("compass3", turned(12.0, (0.0, 0.0, 0.0))),
    ]
    flight = fly(compasses, seconds=60.0, rate_hz=10.0, rng=2)
    path = tmp_path / "three.bin"
    _write(path, flight, _parameters(3))
    agreement = compass_agreement(str(path))
    assert agreement.kind == "pairwise"
    assert agreement.outlier == "compass3"
    assert "COMPASS_ORIENT3" in agreement.text

    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "agreement, as the autopilot corrects them: compass3 disagrees" in out
    assert main(["info", str(path), "--output", "json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert document["agreement"]["outlier"] == "compass3"


def test_three_compasses_that_agree_name_none(tmp_path):
    compasses = [_calibrated(f"compass{n}", np.eye(3)) for n in (1, 2, 3)]
    flight = fly(compasses, seconds=60.0, rate_hz=10.0, rng=3)
    path = tmp_path / "agree.bin"
    _write(path, flight, _parameters(3))
    agreement = compass_agreement(str(path))
    assert agreement.kind == "pairwise"
    assert agreement.outlier is None


def test_two_compasses_against_the_attitude(tmp_path):
    # compass2's calibration in force leaves it 10° off in yaw; the attitude is the truth.
    compasses = [
        _calibrated("compass1", np.eye(3)),
        SimulatedCompass("compass2", mounting=turned(10.0, (0.0, 0.0, 0.0)), noise=20.0),
    ]
    flight = fly(compasses, seconds=60.0, rate_hz=10.0, rng=4)
    path = tmp_path / "two.bin"
    _write(path, flight, _parameters(2))
    agreement = compass_agreement(str(path))
    assert agreement.kind == "headings"
    assert agreement.outlier == "compass2"
    assert "compass2's heading" in agreement.text


def test_two_compasses_without_an_attitude_are_not_judged(tmp_path):
    compasses = [_calibrated("compass1", np.eye(3)), _calibrated("compass2", np.eye(3))]
    flight = fly(compasses, seconds=20.0, rate_hz=10.0, rng=5)
    log = DataFlashLog()
    parameters = _parameters(2)
    parameters_messages(log, [(0.0, name, value) for name, value in parameters.items()])
    for instance, name in enumerate(flight.raw):
        compass_messages(log, instance, flight.time, np.trunc(flight.raw[name] / NT_PER_MG))
    path = tmp_path / "no_attitude.bin"
    log.write(path)
    agreement = compass_agreement(str(path))
    assert agreement.kind == "none"
    assert agreement.outlier is None
    assert "no attitude" in agreement.text


def test_soft_iron_alone_is_no_disagreement(tmp_path):
    # Uncalibrated soft iron on compass3 scales it, but turns it by well under a degree.
    compasses = [
        _calibrated("compass1", np.eye(3)),
        _calibrated("compass2", np.eye(3)),
        SimulatedCompass("compass3", distortion=soft_iron((1.01, 0.99, 1.0), 0.005), noise=20.0),
    ]
    flight = fly(compasses, seconds=60.0, rate_hz=10.0, rng=6)
    path = tmp_path / "soft.bin"
    _write(path, flight, _parameters(3))
    assert compass_agreement(str(path)).outlier is None
