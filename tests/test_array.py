"""Whole arrays: raw readings in, one frame out, and the uniform-field gradient removed."""

from __future__ import annotations

import numpy as np
import pytest

import magalign as ma
from magalign import ArrayCalibration, fit_array
from magalign.gradient import baseline_gradients, gradient_tensor, uniform_gradient_rms
from magalign.simulation import array_positions, simulate_array

FIELD_NT = 50_000.0
# Noise-free data: both the ellipsoid and the Wahba fits are exact up to rounding (~1e-12 of
# the parameters); 1e-9 leaves room for the refinement's stopping rule.
EXACT_ATOL = 1e-9
# Each baseline difference carries the noise of two sensors: sqrt(2) sigma / length.
# Allow 10 % above that floor for the calibration's own error.
FLOOR_MARGIN = 1.10
# |t| of a Gaussian estimate over its reported standard error; 3 sigma per parameter.
SIGMAS = 3.0


@pytest.mark.parametrize("sensors", [2, 4, 8])
def test_noise_free_array_is_recovered_exactly(sensors):
    sim = simulate_array(3000, sensors=sensors, noise=0.0, rng=sensors)
    calibration = fit_array(sim.readings, reference="s1", field=FIELD_NT)
    for name, truth in sim.truth.items():
        intrinsic = calibration.intrinsics[name]
        np.testing.assert_allclose(intrinsic.offset, truth.offset, rtol=0, atol=1e-6)
        np.testing.assert_allclose(intrinsic.matrix, truth.intrinsic_matrix, atol=EXACT_ATOL)
        if name != "s1":
            np.testing.assert_allclose(
                calibration.alignments[name].matrix, truth.alignment, atol=EXACT_ATOL
            )
    corrected = calibration.apply(sim.readings)
    for values in corrected.values():
        # In a uniform field every corrected sensor reads what the reference reads.
        np.testing.assert_allclose(values, corrected["s1"], rtol=0, atol=1e-5)


@pytest.mark.parametrize(("sensors", "noise"), [(2, 0.1), (4, 0.5), (8, 1.0)])
def test_noisy_array_parameters_within_three_standard_errors(sensors, noise):
    sim = simulate_array(6000, sensors=sensors, noise=noise, rng=10 + sensors)
    calibration = fit_array(sim.readings, reference="s1", field=FIELD_NT)
    for name, truth in sim.truth.items():
        intrinsic = calibration.intrinsics[name]
        assert np.all(np.abs(intrinsic.offset - truth.offset) <= SIGMAS * intrinsic.stderr[:3])
        if name == "s1":
            continue
        alignment = calibration.alignments[name]
        true_angles = ma.matrix_to_euler(truth.alignment)
        assert np.all(np.abs(alignment.euler - true_angles) <= SIGMAS * alignment.stderr)


@pytest.mark.parametrize("sensors", [2, 4, 8])
def test_uniform_field_gradient_falls_to_the_noise_floor(sensors):
    noise, spacing = 0.5, 0.5
    sim = simulate_array(5000, sensors=sensors, noise=noise, spacing=spacing, rng=20 + sensors)
    calibration = fit_array(sim.readings, reference="s1", field=FIELD_NT, positions=sim.positions)
    before = uniform_gradient_rms(sim.readings, sim.positions, reference="s1")
    after = uniform_gradient_rms(calibration.apply(sim.readings), sim.positions, reference="s1")
    lengths = [np.linalg.norm(sim.positions[name] - sim.positions["s1"]) for name in sim.positions][
        1:
    ]
    floor = np.sqrt(np.mean([2 * noise**2 / length**2 for length in lengths]))
    assert before > 100 * floor  # 500 nT offsets and 2 % gains make a large false gradient
    assert after < FLOOR_MARGIN * floor


def test_gradient_tensor_of_a_known_linear_field():
    positions = dict(
        zip(["a", "b", "c", "d"], array_positions("tetrahedron", spacing=1.0), strict=True)
    )
    gradient = np.array([[1.0, 2.0, 0.0], [2.0, -3.0, 0.5], [0.0, 0.5, 2.0]])  # nT/m
    base = np.array([[20_000.0, 0.0, 40_000.0]])
    fields = {name: base + gradient @ position for name, position in positions.items()}
    np.testing.assert_allclose(gradient_tensor(fields, positions)[0], gradient, atol=1e-9)
    along = baseline_gradients(fields, positions, reference="a")
    np.testing.assert_allclose(along["b"][0], gradient[:, 0], atol=1e-9)


def test_gradient_tensor_needs_sensors_off_one_plane():
    positions = dict(zip("abcd", array_positions("square"), strict=True))
    fields = {name: np.zeros((1, 3)) for name in positions}
    with pytest.raises(ValueError, match="four or more sensors not in one plane"):
        gradient_tensor(fields, positions)


def test_dipole_makes_a_gradient_that_calibration_keeps():
    sim = simulate_array(
        4000, sensors=4, noise=0.1, dipole=([0.0, 0.0, 50.0], [3.0, 0.0, 0.0]), rng=30
    )
    true = uniform_gradient_rms(sim.fields, sim.positions, reference="s1")
    assert true > 1.0  # the source makes a real gradient of several nT/m
    uniform = simulate_array(4000, sensors=4, noise=0.1, rng=30)
    calibration = fit_array(uniform.readings, reference="s1", field=FIELD_NT)
    # Same array (same seed: same sensor errors), now near the source: what calibration
    # leaves is the source's gradient, not the sensors' errors.
    corrected = calibration.apply(sim.readings)
    measured = uniform_gradient_rms(corrected, sim.positions, reference="s1")
    assert measured == pytest.approx(true, rel=0.05)


def test_array_calibration_round_trips_through_json(tmp_path):
    sim = simulate_array(2000, sensors=4, noise=0.2, rng=40)
    calibration = fit_array(sim.readings, reference="s1", field=FIELD_NT, positions=sim.positions)
    ma.save(calibration, tmp_path / "array.json")
    again = ma.load(tmp_path / "array.json")
    assert isinstance(again, ArrayCalibration)
    assert again == calibration
    np.testing.assert_array_equal(
        again.apply(sim.readings)["s3"], calibration.apply(sim.readings)["s3"]
    )


def test_array_input_errors_are_clear():
    sim = simulate_array(500, sensors=2, noise=0.1, rng=41)
    with pytest.raises(ValueError, match="No sensor 'x' among the readings"):
        fit_array(sim.readings, reference="x", field=FIELD_NT)
    with pytest.raises(ValueError, match="same number of rows"):
        fit_array({"s1": sim.readings["s1"], "s2": sim.readings["s2"][:-1]}, reference="s1")
    calibration = fit_array(sim.readings, reference="s1", field=FIELD_NT)
    with pytest.raises(ValueError, match="No calibration for sensor"):
        calibration.apply({"s9": sim.readings["s1"]})


def test_array_from_the_command_line(tmp_path, capsys):
    from magalign.cli import main
    from magalign.io.files import write_sensors

    pq = pytest.importorskip("pyarrow.parquet")
    sim = simulate_array(3000, sensors=4, noise=0.3, rng=50)
    columns = {"t": np.arange(3000) / 100.0}
    data, cal, out = tmp_path / "raw.csv", tmp_path / "array.json", tmp_path / "out.parquet"
    write_sensors(data, sim.readings, extra=columns)
    assert main(["fit", str(data), "--array", "--field", str(FIELD_NT), "-o", str(cal)]) == 0
    summary = capsys.readouterr().out
    for name in sim.readings:
        assert f"  {name} " in summary  # one row per sensor
    assert main(["apply", str(data), "-c", str(cal), "-o", str(out)]) == 0
    table = pq.read_table(out)
    assert table.column_names == ["t", *(f"{n}_{a}" for n in sim.readings for a in "xyz")]
    corrected = {
        name: np.column_stack([table.column(f"{name}_{axis}").to_numpy() for axis in "xyz"])
        for name in sim.readings
    }
    after = uniform_gradient_rms(corrected, sim.positions, reference="s1")
    before = uniform_gradient_rms(sim.readings, sim.positions, reference="s1")
    assert after < before / 100
    assert main(["info", str(cal)]) == 0
    assert "Array calibration: 4 sensors" in capsys.readouterr().out
