"""Calibration files: exact JSON round trips, save/load, and refusal of what is not ours."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import magalign as ma
from magalign._validation import LARGEST_VALUE
from magalign.calibration.schema import require_sane_gain
from magalign.models import NOISE_MODELS

# Every float64 within the range the schema allows (magalign.calibration.schema), subnormals
# and extremes included: JSON through repr must keep them all.
finite = st.floats(allow_nan=False, allow_infinity=False)
non_negative = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
offsets = st.floats(min_value=-LARGEST_VALUE, max_value=LARGEST_VALUE)
names = st.none() | st.text(min_size=1, max_size=20)
# Gains of a matrix of full rank: drawn entries are kept where the schema accepts the matrix.
gains = st.floats(min_value=-1e3, max_value=1e3)
angles = st.floats(min_value=-np.pi, max_value=np.pi)


def arrays(shape: tuple[int, ...], elements=finite):
    size = int(np.prod(shape))
    return st.lists(elements, min_size=size, max_size=size).map(
        lambda values: np.array(values, dtype=np.float64).reshape(shape)
    )


def is_sane(matrix: np.ndarray) -> bool:
    try:
        require_sane_gain("matrix", matrix)
    except ValueError:
        return False
    return True


def covariances(size: int):
    """Symmetric, with variances >= 0: any bits otherwise."""

    def mirrored(upper: np.ndarray) -> np.ndarray:
        matrix = np.triu(upper, 1) + np.triu(upper, 1).T
        return matrix + np.diag(np.abs(np.diag(upper)))

    return arrays((size, size)).map(mirrored)


@st.composite
def alignments(draw) -> ma.Alignment:
    model = draw(st.sampled_from(sorted(ma.PARAMETER_NAMES)))
    n_parameters = len(ma.PARAMETER_NAMES[model])
    if model == "rotation":
        matrix = ma.euler_to_matrix(draw(angles), draw(angles), draw(angles))
    else:
        matrix = draw(arrays((3, 3), gains).filter(is_sane))
    n_samples = draw(st.integers(min_value=1, max_value=2**53))
    return ma.Alignment(
        matrix=matrix,
        offset=draw(arrays((3,), offsets)) if model == "affine" else np.zeros(3),
        model=model,
        method=draw(st.sampled_from(["lstsq", "quadratic"])),
        n_samples=n_samples,
        residual_rms=draw(arrays((3,), non_negative)),
        covariance=draw(st.none() | covariances(n_parameters)),
        condition_number=draw(st.floats(min_value=1.0, allow_infinity=False)),
        degrees_of_freedom=draw(st.integers(min_value=0, max_value=n_samples)),
        unit=draw(st.sampled_from(["nT", "uT", "mG", "G", "T", "counts"])),
        reference_name=draw(names),
        sensor_name=draw(names),
        warnings=tuple(draw(st.lists(st.text(max_size=40), max_size=3))),
        excitation_ratio=draw(st.none() | st.floats(min_value=0.0, max_value=1.0)),
        # Any ratio >= 0, the infinite one (an exact reference) included, or none.
        noise_ratio=draw(st.none() | st.floats(min_value=0.0, allow_nan=False)),
        noise_model=draw(st.none() | st.sampled_from(NOISE_MODELS)),
        field_rms=draw(st.none() | non_negative),
    )


def assert_identical(actual: ma.Alignment, expected: ma.Alignment) -> None:
    """Field by field, bit for bit (``==`` of Alignment relies on the same, checked here too)."""
    for field in dataclasses.fields(ma.Alignment):
        a, b = getattr(actual, field.name), getattr(expected, field.name)
        if isinstance(b, np.ndarray):
            assert isinstance(a, np.ndarray), field.name
            assert a.dtype == np.float64, field.name
            assert a.shape == b.shape, field.name
            # Bit patterns, so that -0.0 and the last ulp are checked as well.
            assert a.tobytes() == b.tobytes(), field.name
        else:
            assert a == b, field.name
            assert type(a) is type(b), field.name
    assert actual == expected


@pytest.fixture(scope="module")
def fits() -> dict[str, ma.Alignment]:
    sim = ma.simulate(300, noise=1.0, offset=[10.0, -20.0, 5.0], rng=31)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.MisfitWarning)  # Table 1's matrix is no rotation
        results = _fits_of(sim)
    return {f"{model}-{method}": fit for (model, method), fit in results.items()}


def _fits_of(sim: ma.Simulation) -> dict[tuple[str, str], ma.Alignment]:
    return {
        (model, method): ma.fit_alignment(sim.reference, sim.sensor, model=model, method=method)
        for model, method in [
            ("linear", "lstsq"),
            ("affine", "lstsq"),
            ("rotation", "lstsq"),
            ("linear", "quadratic"),
        ]
    }


@pytest.fixture
def fit(fits) -> ma.Alignment:
    return fits["affine-lstsq"]


# --- Round trips -----------------------------------------------------------------------------


@given(alignments())
def test_json_round_trip_is_exact(alignment):
    text = alignment.to_json()
    assert_identical(ma.Alignment.from_json(text), alignment)
    assert_identical(ma.Alignment.from_dict(alignment.to_dict()), alignment)
    # What was written is plain JSON, readable without magalign.
    document = json.loads(text)
    assert document["type"] == ma.Alignment.TYPE
    assert document["model"] == alignment.model


@pytest.mark.parametrize(
    "key", ["linear-lstsq", "affine-lstsq", "rotation-lstsq", "linear-quadratic"]
)
def test_real_fits_round_trip(fits, key):
    fit = fits[key]
    assert_identical(ma.Alignment.from_json(fit.to_json()), fit)
    if key == "linear-quadratic":
        assert fit.covariance.shape == (9, 9)  # the paper's method has a covariance too


def test_fit_without_covariance_round_trips():
    # Euler angles at gimbal lock have no covariance.
    sim = ma.simulate(200, misalignment=[0.3, np.pi / 2, 0.0], noise=1.0, rng=47)
    with pytest.warns(ma.CalibrationWarning, match="gimbal lock"):
        fit = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    assert fit.covariance is None
    assert_identical(ma.Alignment.from_json(fit.to_json()), fit)


def test_equality_sees_a_one_ulp_change(fit):
    # The exact round-trip tests would be vacuous if == ignored small differences.
    matrix = fit.matrix.copy()
    matrix[1, 2] = np.nextafter(matrix[1, 2], np.inf)
    assert dataclasses.replace(fit, matrix=matrix) != fit
    assert dataclasses.replace(fit, covariance=None) != fit
    assert dataclasses.replace(fit, sensor_name="other") != fit


def test_round_trip_keeps_the_behaviour(fit):
    again = ma.Alignment.from_json(fit.to_json())
    readings = np.random.default_rng(32).normal(0.0, 3e4, size=(10, 3))
    np.testing.assert_array_equal(again.apply(readings), fit.apply(readings))
    np.testing.assert_array_equal(again.stderr, fit.stderr)
    assert again.parameter_names == ma.PARAMETER_NAMES["affine"]


# --- Files -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "key", ["linear-lstsq", "affine-lstsq", "rotation-lstsq", "linear-quadratic"]
)
def test_save_and_load(fits, key, tmp_path):
    path = tmp_path / "calibration.json"
    ma.save(fits[key], path)
    loaded = ma.load(path)
    assert isinstance(loaded, ma.Alignment)
    assert_identical(loaded, fits[key])
    # Only the file itself: the atomic write leaves no temporary file behind.
    assert [entry.name for entry in tmp_path.iterdir()] == ["calibration.json"]


def test_save_accepts_a_string_path_and_replaces_an_existing_file(fits, tmp_path):
    path = tmp_path / "calibration.json"
    path.write_text("old content", encoding="utf-8")
    ma.save(fits["rotation-lstsq"], str(path))
    assert_identical(ma.load(str(path)), fits["rotation-lstsq"])


def test_file_is_versioned_json(fit, tmp_path):
    path = tmp_path / "calibration.json"
    ma.save(fit, path)
    document = json.loads(path.read_text(encoding="utf-8"))
    assert document["type"] == "alignment"
    assert isinstance(document["format_version"], int)
    # Version 1: the fit has no current's interference, the one thing version 2 adds.
    assert document["format_version"] == fit.format_version == 1
    assert document["matrix"] == fit.matrix.tolist()
    assert document["parameter_names"] == list(ma.PARAMETER_NAMES["affine"])
    assert len(document["covariance"]) == len(ma.PARAMETER_NAMES["affine"])


# --- Refusals --------------------------------------------------------------------------------


def edited(fit: ma.Alignment, **changes) -> str:
    """The fit's JSON with fields replaced (value None here means: remove the field)."""
    document = fit.to_dict()
    for key, value in changes.items():
        if value is None:
            del document[key]
        else:
            document[key] = value
    return json.dumps(document)


def test_unknown_type_is_refused(fit, tmp_path):
    text = edited(fit, type="gradiometer-tensor")
    path = tmp_path / "calibration.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=r"Unknown calibration type 'gradiometer-tensor'"):
        ma.load(path)
    with pytest.raises(ValueError, match=r"holds a 'gradiometer-tensor', not an 'alignment'"):
        ma.Alignment.from_json(text)


@pytest.mark.parametrize(
    ("version", "expected"),
    [
        # Only a newer version asks for a newer magalign.
        (ma.Alignment.FORMAT_VERSION + 1, r"format_version 3;.*upgrade magalign or refit"),
        (
            0,
            r"format_version 0, which no magalign wrote: 'alignment' files have format_version 1 "
            r"or 2",
        ),
        ("1", r"format_version '1', which is not an integer"),
        (None, r"no `format_version` field: it is not a magalign calibration, or was edited"),
    ],
)
def test_unknown_format_version_is_refused(fit, tmp_path, version, expected):
    document = fit.to_dict()
    if version is None:
        del document["format_version"]
    else:
        document["format_version"] = version
    text = json.dumps(document)
    with pytest.raises(ValueError, match=expected) as refusal:
        ma.Alignment.from_json(text)
    if version != ma.Alignment.FORMAT_VERSION + 1:
        assert "upgrade" not in str(refusal.value)
    path = tmp_path / "calibration.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=expected):
        ma.load(path)


@pytest.mark.parametrize(
    "field",
    ["matrix", "offset", "model", "method", "n_samples", "residual_rms", "covariance", "unit"],
)
def test_missing_field_is_refused(fit, field):
    with pytest.raises(ValueError, match=rf"missing the field '{field}'"):
        ma.Alignment.from_json(edited(fit, **{field: None}))


def test_missing_type_is_refused(fit):
    with pytest.raises(ValueError, match=r"no `type` field"):
        ma.Alignment.from_json(edited(fit, type=None))
    with pytest.raises(ValueError, match=r"no `type` field"):
        ma.Alignment.from_json("[1, 2, 3]")


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"matrix": [[1.0, 0.0], [0.0, 1.0]]}, r"'matrix' has shape \(2, 2\), expected \(3, 3\)"),
        ({"offset": ["a", "b", "c"]}, r"'offset' is not numeric"),
        ({"covariance": [[1.0]]}, r"'covariance' has shape \(1, 1\), expected \(12, 12\)"),
        ({"model": "projective"}, r"'model' is 'projective'; expected one of"),
    ],
)
def test_malformed_field_is_refused(fit, changes, message):
    with pytest.raises(ValueError, match=message):
        ma.Alignment.from_json(edited(fit, **changes))


@pytest.mark.parametrize("text", ["", "not json", '{"type": "alignment",', "{'type': 1}"])
def test_non_json_text_is_refused(text, tmp_path):
    with pytest.raises(ValueError, match=r"Calibration file is not valid JSON"):
        ma.Alignment.from_json(text)
    path = tmp_path / "calibration.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=r"Calibration file is not valid JSON"):
        ma.load(path)


def test_unreadable_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"Cannot read calibration file .*missing\.json"):
        ma.load(tmp_path / "missing.json")
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match=r"is not UTF-8 text"):
        ma.load(binary)


def test_non_finite_values_are_not_written(fit):
    # JSON has no NaN: writing one must fail loudly rather than produce an unreadable file.
    broken = dataclasses.replace(fit, condition_number=float("nan"))
    with pytest.raises(ValueError, match=r"Out of range float values are not JSON compliant"):
        broken.to_json()


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"method": "bogus"}, r"method"),
        ({"n_samples": 3.7}, r"n_samples"),
        ({"warnings": "abc"}, r"warnings"),
        ({"unit": 5}, r"unit"),
    ],
    ids=["unknown-method", "fractional-n_samples", "string-warnings", "numeric-unit"],
)
def test_from_dict_refuses_ill_typed_fields(fit, changes, message):
    with pytest.raises(ValueError, match=message):
        ma.Alignment.from_json(edited(fit, **changes))
