"""Input validation, degenerate recordings and warnings of fit_alignment."""

from __future__ import annotations

import contextlib
import re
import warnings

import numpy as np
import pytest

import magalign as ma

# Exact data over a circle or cone: the fitted matrix is the truth to a few ulp (see
# test_fit_exact.py for the reasoning).
MATRIX_ATOL = 1e-12
# A direction printed with two decimals (as the messages do) is within 0.005 per component of
# the true unit vector: its dot product with it exceeds 1 - 3 * 0.005**2 / 2 - 0.005 * sqrt(3).
PRINTED_DIRECTION_MIN_DOT = 0.99
# Euler angles from 200 readings of 5e4 nT with 1 nT noise are good to ~1e-6 rad.
NOISY_ANGLE_ATOL = 1e-4

MODEL_METHODS = [
    ("linear", "lstsq"),
    ("affine", "lstsq"),
    ("rotation", "lstsq"),
    ("linear", "quadratic"),
]
AXES = ("x", "y", "z")
COLUMNS = ("h11, h21, h31", "h12, h22, h32", "h13, h23, h33")


@pytest.fixture
def data() -> tuple[np.ndarray, np.ndarray]:
    sim = ma.simulate(10, rng=41)
    return sim.reference, sim.sensor


@contextlib.contextmanager
def no_calibration_warning():
    """Context in which a CalibrationWarning is an error."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", ma.CalibrationWarning)
        yield


# --- Shapes, lengths, values --------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(5, 4), (5, 2), (3,), (5,), (2, 5, 3), ()])
@pytest.mark.parametrize("argument", ["reference", "sensor"])
def test_wrong_shape_is_refused(argument, shape):
    good = ma.simulate(5, rng=42)
    arrays = {"reference": good.reference, "sensor": good.sensor}
    arrays[argument] = np.ones(shape)
    expected = f"Expected `{argument}` to have shape (N, 3), got {shape}."
    with pytest.raises(ValueError, match=re.escape(expected)):
        ma.fit_alignment(arrays["reference"], arrays["sensor"])


def test_non_numeric_input_is_refused(data):
    reference, _ = data
    with pytest.raises(ValueError, match=r"Expected `sensor` to be numeric of shape \(N, 3\)"):
        ma.fit_alignment(reference, [["a", "b", "c"]] * 10)


def test_length_mismatch_is_refused(data):
    reference, sensor = data
    with pytest.raises(
        ValueError,
        match=r"`reference` and `sensor` must have the same number of rows .* got 9 and 10\.",
    ):
        ma.fit_alignment(reference[:9], sensor)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("argument", ["reference", "sensor"])
def test_non_finite_values_are_refused(data, argument, bad):
    arrays = dict(zip(["reference", "sensor"], (array.copy() for array in data), strict=True))
    arrays[argument][3, 1] = bad
    arrays[argument][7, 2] = bad
    with pytest.raises(
        ValueError,
        match=re.escape(
            f"`{argument}` contains 2 non-finite value(s) (NaN or inf), the first in row 3"
        ),
    ):
        ma.fit_alignment(arrays["reference"], arrays["sensor"])


@pytest.mark.parametrize(
    ("model", "method", "minimum"),
    [
        ("linear", "lstsq", 3),
        ("affine", "lstsq", 4),
        ("rotation", "lstsq", 2),
        ("linear", "quadratic", 6),
    ],
)
def test_too_few_samples_are_refused(model, method, minimum):
    n_parameters = len(ma.PARAMETER_NAMES[model])
    sim = ma.simulate(minimum - 1, rng=43)
    expected = (
        f"The {model} model by method={method!r} needs at least {minimum} samples "
        f"({n_parameters} parameters), got {minimum - 1}."
    )
    with pytest.raises(ValueError, match=re.escape(expected)):
        ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method)
    # Weighted: only samples with a positive weight count.
    sim = ma.simulate(minimum + 5, rng=44)
    weights = np.zeros(minimum + 5)
    weights[: minimum - 1] = 1.0
    with pytest.raises(ValueError, match=re.escape(expected)):
        ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method, weights=weights)


def test_no_samples_are_refused():
    with pytest.raises(ValueError, match=r"needs at least 3 samples \(9 parameters\), got 0"):
        ma.fit_alignment(np.empty((0, 3)), np.empty((0, 3)))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"model": "projective"}, "Unknown `model` 'projective'; expected one of 'linear', "),
        ({"model": "Linear"}, "Unknown `model` 'Linear'"),
        ({"method": "svd"}, "Unknown `method` 'svd'; expected one of 'lstsq', 'quadratic', 'tls'."),
        (
            {"model": "affine", "method": "quadratic"},
            "estimates the linear model only, not model='affine'",
        ),
        (
            {"model": "rotation", "method": "quadratic"},
            "estimates the linear model only, not model='rotation'",
        ),
    ],
)
def test_unknown_or_incompatible_options_are_refused(data, options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        ma.fit_alignment(*data, **options)


def test_options_are_keyword_only(data):
    with pytest.raises(TypeError):
        ma.fit_alignment(*data, "affine")  # type: ignore[misc]


@pytest.mark.parametrize(
    ("weights", "message"),
    [
        ([-1.0] + [1.0] * 9, "`weights` must be non-negative; got negative values."),
        ([1.0] * 9, "Expected `weights` to have shape (10,), got (9,)."),
        (np.ones((10, 1)), "Expected `weights` to have shape (10,), got (10, 1)."),
        (np.ones((10, 3)), "Expected `weights` to have shape (10,), got (10, 3)."),
        (2.0, "Expected `weights` to have shape (10,), got ()."),
        ([np.nan] + [1.0] * 9, "`weights` contains 1 non-finite value(s) (NaN or inf)"),
        (
            [1.0] * 9 + [np.inf],
            "`weights` contains 1 non-finite value(s) (NaN or inf), the first in row 9",
        ),
        ([0.0] * 10, "`weights` are all zero: no sample would be used."),
    ],
    ids=["negative", "short", "column", "matrix", "scalar", "nan", "inf", "all-zero"],
)
def test_bad_weights_are_refused(data, weights, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        ma.fit_alignment(*data, weights=weights)


def test_errors_are_value_errors():
    assert issubclass(ma.DegenerateDataError, ValueError)
    assert issubclass(ma.CalibrationWarning, UserWarning)


# --- Degenerate recordings ------------------------------------------------------------------------


def readings_without_axis(axis: int, field_nt: float) -> np.ndarray:
    """A turn about sensor axis ``axis``: the field sweeps the plane of the other two axes."""
    turn = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
    readings = np.zeros((48, 3))
    first, second = (index for index in range(3) if index != axis)
    readings[:, first] = field_nt * np.cos(turn)
    readings[:, second] = field_nt * np.sin(turn)
    return readings


@pytest.mark.parametrize("method", ["lstsq", "quadratic"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_planar_readings_are_degenerate_for_the_linear_model(axis, method, table1, field_nt):
    sensor = readings_without_axis(axis, field_nt)
    reference = sensor @ table1.T
    others = " or ".join(name for index, name in enumerate(AXES) if index != axis)
    with pytest.raises(ma.DegenerateDataError) as caught:
        ma.fit_alignment(reference, sensor, method=method)
    message = str(caught.value)
    assert "does not excite the linear model" in message
    assert f"along the sensor's {AXES[axis]} axis" in message
    assert f"cannot be determined ({COLUMNS[axis]})" in message
    assert f"turn the array about its {others} axis as well" in message


def test_tilted_plane_names_the_missing_direction(table1, field_nt):
    tilt = ma.euler_to_matrix(0.4, 0.5, 0.6)
    sensor = readings_without_axis(2, field_nt) @ tilt.T
    normal = tilt[:, 2]  # the image of the plane's normal, z
    with pytest.raises(ma.DegenerateDataError, match=r"direction \(") as caught:
        ma.fit_alignment(sensor @ table1.T, sensor)
    printed = re.search(r"direction \((-?[\d.]+), (-?[\d.]+), (-?[\d.]+)\)", str(caught.value))
    assert printed is not None
    direction = np.array([float(value) for value in printed.groups()])
    assert abs(direction @ normal) > PRINTED_DIRECTION_MIN_DOT
    assert "cannot be determined" in str(caught.value)


def test_planar_readings_are_degenerate_even_with_noise(table1, field_nt):
    # 1 nT of noise off the plane is 2e-5 of the field: far below any usable excitation.
    rng = np.random.default_rng(45)
    sensor = readings_without_axis(2, field_nt) + rng.normal(0.0, 1.0, (48, 3))
    reference = sensor @ table1.T + rng.normal(0.0, 1.0, (48, 3))
    with pytest.raises(ma.DegenerateDataError, match=re.escape("(h13, h23, h33)")):
        ma.fit_alignment(reference, sensor)


def test_cone_is_degenerate_for_the_affine_model_only(cone_readings, table1):
    offset = np.array([30.0, -20.0, 10.0])
    reference = cone_readings @ table1.T + offset
    with pytest.raises(ma.DegenerateDataError) as caught:
        ma.fit_alignment(reference, cone_readings, model="affine")
    message = str(caught.value)
    assert "does not excite the affine model" in message
    assert "hardly varied along the sensor's z axis" in message
    assert "offset and the matrix column for that direction cannot be told apart" in message
    assert "(h13, h23, h33)" in message
    # The same cone determines the linear model (readings not in a plane through 0) ...
    with no_calibration_warning():
        linear = ma.fit_alignment(cone_readings @ table1.T, cone_readings, model="linear")
    np.testing.assert_allclose(linear.matrix, table1, rtol=0, atol=MATRIX_ATOL)


TILTED_LINE = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)


def assert_names_direction(message: str, direction: np.ndarray) -> None:
    """The message names ``direction``: as an axis, or as a printed unit vector."""
    axis = int(np.argmax(np.abs(direction)))
    if abs(direction[axis]) == 1.0:
        assert f"along the sensor's {AXES[axis]} axis" in message
        return
    printed = re.search(r"direction \((-?[\d.]+), (-?[\d.]+), (-?[\d.]+)\)", message)
    assert printed is not None, message
    named = np.array([float(value) for value in printed.groups()])
    assert abs(named @ direction) > PRINTED_DIRECTION_MIN_DOT


@pytest.mark.parametrize(
    ("direction", "magnitudes"),
    [
        pytest.param(np.array([1.0, 0.0, 0.0]), np.full(20, 5e4), id="x-axis"),
        pytest.param(TILTED_LINE, np.full(20, 5e4), id="constant"),
        pytest.param(TILTED_LINE, np.linspace(1e4, 5e4, 20), id="varying"),
        pytest.param(TILTED_LINE, np.linspace(-5e4, 5e4, 20), id="both-signs"),
    ],
)
def test_one_direction_is_degenerate_for_the_rotation_model(direction, magnitudes):
    sensor = np.outer(magnitudes, direction)
    reference = sensor @ ma.euler_to_matrix(0.1, 0.2, 0.3).T
    with pytest.raises(ma.DegenerateDataError) as caught:
        ma.fit_alignment(reference, sensor, model="rotation")
    message = str(caught.value)
    assert "does not excite the rotation model" in message
    assert "the rotation about that direction cannot be determined" in message
    assert_names_direction(message, direction)


def test_planar_readings_determine_the_rotation_model(planar_readings, cone_readings):
    rotation = ma.euler_to_matrix(0.1, -0.2, 0.3)
    for sensor in (planar_readings, cone_readings):
        with no_calibration_warning():
            fit = ma.fit_alignment(sensor @ rotation.T, sensor, model="rotation")
        np.testing.assert_allclose(fit.matrix, rotation, rtol=0, atol=MATRIX_ATOL)


@pytest.mark.filterwarnings("ignore:The residual covariance is singular")
def test_two_directions_determine_the_rotation_model():
    rotation = ma.euler_to_matrix(-0.7, 0.4, 1.1)
    sensor = np.array([[5e4, 0.0, 0.0], [0.0, 3e4, 4e4]])
    fit = ma.fit_alignment(sensor @ rotation.T, sensor, model="rotation")
    np.testing.assert_allclose(fit.matrix, rotation, rtol=0, atol=MATRIX_ATOL)


@pytest.mark.parametrize("model", ["linear", "affine", "rotation"])
def test_all_zero_readings_are_degenerate(model):
    with pytest.raises(ma.DegenerateDataError, match=r"readings are all zero"):
        ma.fit_alignment(np.ones((10, 3)), np.zeros((10, 3)), model=model)


# --- Warnings ------------------------------------------------------------------------------------


def nearly_planar(field_nt: float, out_of_plane: float) -> np.ndarray:
    """A turn about z with the field tipped by ``out_of_plane`` of its size, alternately ±."""
    readings = readings_without_axis(2, field_nt)
    readings[:, 2] = out_of_plane * field_nt * np.where(np.arange(48) % 2, 1.0, -1.0)
    return readings


def test_weak_excitation_warns_but_fits(table1, field_nt):
    # A z component of 2% of the field: RMS ratio 0.02 / sqrt(1/2) = 0.03, between the
    # degenerate (1e-3) and weak (0.1) thresholds documented in magalign.excitation.
    sensor = nearly_planar(field_nt, 0.02)
    with pytest.warns(ma.CalibrationWarning, match=r"Weak excitation: .*sensor's z axis"):
        fit = ma.fit_alignment(sensor @ table1.T, sensor)
    assert len(fit.warnings) == 1
    assert fit.warnings[0].startswith("Weak excitation")
    assert "z axis" in fit.warnings[0]
    np.testing.assert_allclose(fit.matrix, table1, rtol=0, atol=MATRIX_ATOL)
    # condition = (strongest / weakest RMS)^2 = 1 / 0.028^2 ~ 1250; the weak threshold (ratio
    # 0.1) corresponds to 100.
    assert fit.condition_number > 100.0


def test_adequate_excitation_does_not_warn(table1, field_nt):
    sensor = nearly_planar(field_nt, 0.5)
    with no_calibration_warning():
        fit = ma.fit_alignment(sensor @ table1.T, sensor)
    assert fit.warnings == ()


def test_no_degree_of_freedom_is_refused():
    # Issue 9: a fit that cannot estimate its noise is no calibration (it used to warn).
    sim = ma.simulate(3, rng=46)
    with pytest.raises(
        ma.DegenerateDataError, match=r"needs at least 4 samples to estimate its noise .*got 3"
    ):
        ma.fit_alignment(sim.reference, sim.sensor)
    four = ma.simulate(4, rng=46)
    assert ma.fit_alignment(four.reference, four.sensor).degrees_of_freedom == 1


def test_gimbal_lock_rotation_has_no_euler_covariance():
    sim = ma.simulate(200, misalignment=[0.3, np.pi / 2, 0.0], noise=1.0, rng=47)
    with pytest.warns(ma.CalibrationWarning, match=r"gimbal lock"):
        fit = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    assert fit.covariance is None
    assert fit.euler[1] == pytest.approx(np.pi / 2, abs=NOISY_ANGLE_ATOL)


# --- Inputs are left alone ---------------------------------------------------------------------


@pytest.mark.parametrize(("model", "method"), MODEL_METHODS)
@pytest.mark.filterwarnings("ignore::magalign.MisfitWarning")  # Table 1's matrix is no rotation
def test_inputs_are_not_modified(model, method):
    sim = ma.simulate(60, noise=1.0, offset=[5.0, 6.0, 7.0], rng=48)
    reference, sensor = sim.reference.copy(), sim.sensor.copy()
    weights = np.random.default_rng(49).uniform(0.5, 1.5, size=60)
    originals = [reference.copy(), sensor.copy(), weights.copy()]
    for array in (reference, sensor, weights):
        array.flags.writeable = False  # any write in place would raise
    fit = ma.fit_alignment(reference, sensor, model=model, method=method, weights=weights)
    for array, original in zip((reference, sensor, weights), originals, strict=True):
        np.testing.assert_array_equal(array, original)
    corrected = fit.apply(sensor)
    np.testing.assert_array_equal(sensor, originals[1])
    assert corrected is not sensor
    assert not np.shares_memory(corrected, sensor)


def test_inputs_in_place_writable_arrays_stay_unchanged():
    # Writable (and Fortran-ordered) inputs: the fit must copy rather than scale them in place.
    sim = ma.simulate(40, noise=1.0, rng=50)
    reference = np.asfortranarray(sim.reference)
    sensor = np.asfortranarray(sim.sensor)
    weights = np.linspace(0.5, 2.0, 40)
    before = (reference.copy(), sensor.copy(), weights.copy())
    ma.fit_alignment(reference, sensor, weights=weights, model="affine")
    for array, original in zip((reference, sensor, weights), before, strict=True):
        np.testing.assert_array_equal(array, original)


def test_lists_and_integers_are_accepted(table1):
    sim = ma.simulate(30, rng=51)
    sensor = np.round(sim.sensor).astype(np.int64)
    reference = sensor @ table1.T
    fit = ma.fit_alignment(reference.tolist(), sensor.tolist())
    np.testing.assert_allclose(fit.matrix, table1, rtol=0, atol=MATRIX_ATOL)


def test_apply_validates_its_input():
    sim = ma.simulate(20, rng=52)
    fit = ma.fit_alignment(sim.reference, sim.sensor)
    np.testing.assert_allclose(fit.apply(sim.sensor[0]), sim.reference[0], rtol=1e-12)
    with pytest.raises(ValueError, match=re.escape("Expected `sensor` to have shape (N, 3)")):
        fit.apply(np.ones((4, 2)))
    with pytest.raises(ValueError, match=r"`sensor` contains 1 non-finite value"):
        fit.apply([np.nan, 0.0, 0.0])
