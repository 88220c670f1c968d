"""The simulated compass dance (``simulate_flight``) and the logs written of it."""

from __future__ import annotations

import numpy as np
import pytest

from magalign.io.logs.simulated import write_flight_ulog
from magalign.rotation import euler_to_matrix
from magalign.simulation import FlightCompass, simulate_flight

FIELD_NED = np.array([18_000.0, 500.0, 45_000.0])
# Float64 sums of a few products of numbers near 1e5 nT: rounding far below 1e-6 nT.
EXACT_NT = 1e-6
# A ULog stores float32 Gauss: 2**-24 relative of a reading up to 1 G (1e5 nT), 0.006 nT.
FLOAT32_NT = 0.01


def _compass(noise: float = 0.0) -> FlightCompass:
    return FlightCompass(
        "mag",
        mounting=euler_to_matrix(*np.deg2rad([90.0, 2.0, -1.0])),
        distortion=np.array([[1.02, 0.01, 0.0], [0.01, 0.97, -0.02], [0.0, -0.02, 1.05]]),
        offset=np.array([3_000.0, -2_000.0, 1_000.0]),
        interference=np.array([50.0, -20.0, 80.0]),
        noise=noise,
    )


def test_the_dance_sweeps_every_direction_at_the_fields_magnitude():
    flight = simulate_flight([_compass()], seconds=60.0, rate_hz=20.0, field=FIELD_NED)
    assert flight.time.shape == (1200,)
    magnitude = np.linalg.norm(flight.body_field, axis=1)
    np.testing.assert_allclose(magnitude, np.linalg.norm(FIELD_NED), rtol=1e-12)
    # Every octant of the body is visited: the field points every way.
    octants = {tuple(row) for row in np.sign(flight.body_field).astype(int)}
    assert len(octants) == 8
    assert flight.current.min() == pytest.approx(4.0, abs=0.1)
    assert flight.current.max() == pytest.approx(34.0, abs=0.1)
    yaw = flight.euler_degrees[:, 2]
    assert yaw.min() >= 0.0
    assert yaw.max() < 360.0


def test_a_noise_free_compass_reads_the_model_and_its_truth_undoes_it():
    compass = _compass()
    flight = simulate_flight([compass], seconds=20.0, field=FIELD_NED)
    raw = flight.raw["mag"]
    expected = (
        flight.body_field @ (compass.distortion @ compass.mounting.T).T
        + compass.offset
        + flight.current[:, None] * compass.interference
    )
    np.testing.assert_allclose(raw, expected, atol=EXACT_NT)
    back = compass.body_from_raw(raw, flight.current)
    np.testing.assert_allclose(back, flight.body_field, atol=EXACT_NT)


def test_the_seed_draws_the_noise_only():
    one = simulate_flight([_compass(20.0)], seconds=10.0, rng=1)
    same = simulate_flight([_compass(20.0)], seconds=10.0, rng=1)
    other = simulate_flight([_compass(20.0)], seconds=10.0, rng=2)
    np.testing.assert_array_equal(one.raw["mag"], same.raw["mag"])
    assert not np.array_equal(one.raw["mag"], other.raw["mag"])
    np.testing.assert_array_equal(one.body_field, other.body_field)
    # 20 nT of noise: the spread of the difference of two draws is 20·√2, within 10 %.
    spread = np.std(one.raw["mag"] - other.raw["mag"])
    assert spread == pytest.approx(20.0 * np.sqrt(2.0), rel=0.1)


@pytest.mark.parametrize(
    ("arguments", "match"),
    [
        ({"seconds": 0.0}, "seconds"),
        ({"rate_hz": -1.0}, "rate_hz"),
        ({"field": [1.0, 2.0]}, "field"),
    ],
)
def test_bad_arguments_are_refused(arguments, match):
    with pytest.raises(ValueError, match=match):
        simulate_flight([_compass()], **arguments)


def test_two_compasses_of_one_name_are_refused():
    with pytest.raises(ValueError, match="different names"):
        simulate_flight([_compass(), _compass()])


def test_a_ulog_of_the_flight_reads_back_raw(tmp_path):
    pytest.importorskip("pyulog")
    from magalign.io.logs import read_log

    first = _compass()
    second = FlightCompass("other", offset=np.array([100.0, 200.0, 300.0]))
    flight = simulate_flight([first, second], seconds=20.0, field=FIELD_NED)
    path = tmp_path / "flight.ulg"
    parameters = {"CAL_MAG0_ID": 396809, "CAL_MAG0_ROT": 0, "CAL_MAG1_ID": 396825}
    write_flight_ulog(
        path, flight, parameters, place=(52.0, 10.0, 50.0), utc="2025-01-01T00:00:00",
        device_ids=[396809, 396825],
    )  # fmt: skip
    table = read_log(path).table
    read = np.column_stack([table[f"mag0_{axis}"].to_numpy() for axis in "xyz"])
    np.testing.assert_allclose(read, flight.raw["mag"], atol=FLOAT32_NT)
    np.testing.assert_allclose(table["current"].to_numpy()[::2], flight.current[::2], rtol=1e-6)
