"""Intrinsic calibration files: exact JSON round trips, save/load, refusal of what is not ours."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import magalign as ma
from magalign._validation import LARGEST_VALUE, SMALLEST_VALUE
from magalign.models import INTRINSIC_PARAMETER_NAMES

# Every float64 within the range the schema allows (magalign.calibration.schema), subnormals
# and extremes included: JSON through repr must keep them all.
finite = st.floats(allow_nan=False, allow_infinity=False)
non_negative = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
offsets = st.floats(min_value=-LARGEST_VALUE, max_value=LARGEST_VALUE)
# Gains and the off-diagonal entries that keep a matrix positive definite (Gershgorin: each
# diagonal entry above the sum of its row's others).
gains = st.floats(min_value=0.5, max_value=2.0)
cross = st.floats(min_value=-0.2, max_value=0.2)


def arrays(shape: tuple[int, ...], elements=finite):
    size = int(np.prod(shape))
    return st.lists(elements, min_size=size, max_size=size).map(
        lambda values: np.array(values, dtype=np.float64).reshape(shape)
    )


@st.composite
def matrices(draw, model: str) -> np.ndarray:
    """A matrix of the model's structure (symmetric, diagonal, multiple of the identity)."""
    if model == "sphere":
        return draw(gains) * np.eye(3)
    if model == "diagonal":
        return np.diag(draw(arrays((3,), gains)))
    upper = draw(arrays((3, 3), cross))
    return np.diag(draw(arrays((3,), gains))) + np.triu(upper, 1) + np.triu(upper, 1).T


def covariances(size: int):
    """Symmetric, with variances >= 0: any bits otherwise."""

    def mirrored(upper: np.ndarray) -> np.ndarray:
        matrix = np.triu(upper, 1) + np.triu(upper, 1).T
        return matrix + np.diag(np.abs(np.diag(upper)))

    return arrays((size, size)).map(mirrored)


@st.composite
def intrinsics(draw) -> ma.Intrinsic:
    model = draw(st.sampled_from(sorted(INTRINSIC_PARAMETER_NAMES)))
    n_parameters = len(INTRINSIC_PARAMETER_NAMES[model])
    counts = st.integers(min_value=0, max_value=2**53)
    n_samples = draw(st.integers(min_value=1, max_value=2**53))
    return ma.Intrinsic(
        matrix=draw(matrices(model)),
        offset=draw(arrays((3,), offsets)),
        model=model,
        field=draw(st.none() | st.floats(min_value=SMALLEST_VALUE, max_value=LARGEST_VALUE)),
        n_samples=n_samples,
        residual_rms=draw(non_negative),
        covariance=draw(st.none() | covariances(n_parameters)),
        degrees_of_freedom=draw(st.integers(min_value=0, max_value=n_samples)),
        condition_number=draw(st.floats(min_value=1.0, allow_infinity=False)),
        magnitude_spread=draw(non_negative),
        coverage=draw(st.floats(min_value=0.0, max_value=1.0)),
        converged=draw(st.booleans()),
        iterations=draw(counts),
        unit=draw(st.sampled_from(["nT", "uT", "mG", "G", "T", "counts"])),
        sensor_name=draw(st.none() | st.text(min_size=1, max_size=20)),
        warnings=tuple(draw(st.lists(st.text(max_size=40), max_size=3))),
    )


def assert_identical(actual: ma.Intrinsic, expected: ma.Intrinsic) -> None:
    """Field by field, bit for bit, types included (``==`` relies on the same)."""
    for field in dataclasses.fields(ma.Intrinsic):
        a, b = getattr(actual, field.name), getattr(expected, field.name)
        if isinstance(b, np.ndarray):
            assert isinstance(a, np.ndarray), field.name
            assert a.dtype == np.float64, field.name
            assert a.shape == b.shape, field.name
            assert a.tobytes() == b.tobytes(), field.name  # -0.0 and the last ulp as well
        else:
            assert a == b, field.name
            assert type(a) is type(b), field.name
    assert actual == expected


@pytest.fixture(scope="module")
def fits() -> dict[str, ma.Intrinsic]:
    rng = np.random.default_rng(51)
    u = rng.standard_normal((500, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    raw = 50_000.0 * u @ np.diag([1.01, 0.98, 1.02]) + [120.0, -300.0, 45.0]
    raw += rng.normal(0.0, 1.0, raw.shape)
    fits = {
        model: ma.fit_intrinsic(raw, field=50_000.0, model=model)
        for model in ("ellipsoid", "diagonal", "sphere")
    }
    fits["counts"] = ma.fit_intrinsic(raw / 7.0, unit="counts")
    return fits


@given(intrinsics())
def test_json_round_trip_is_exact(calibration):
    text = calibration.to_json()
    assert_identical(ma.Intrinsic.from_json(text), calibration)
    assert_identical(ma.Intrinsic.from_dict(calibration.to_dict()), calibration)
    document = json.loads(text)  # plain JSON, readable without magalign
    assert document["type"] == "intrinsic"
    assert document["format_version"] == 1
    assert document["parameter_names"] == list(INTRINSIC_PARAMETER_NAMES[calibration.model])


@pytest.mark.parametrize("key", ["ellipsoid", "diagonal", "sphere", "counts"])
def test_real_fits_round_trip_through_files(fits, key, tmp_path):
    path = tmp_path / "intrinsic.json"
    ma.save(fits[key], path)
    loaded = ma.load(path)
    assert isinstance(loaded, ma.Intrinsic)
    assert_identical(loaded, fits[key])
    readings = np.random.default_rng(52).normal(0.0, 3e4, (10, 3))
    np.testing.assert_array_equal(loaded.apply(readings), fits[key].apply(readings))
    np.testing.assert_array_equal(loaded.stderr, fits[key].stderr)
    document = json.loads(path.read_text(encoding="utf-8"))
    assert document["direction"] == "calibrated = matrix @ (raw - offset)"


def test_counts_fit_records_its_unit_and_no_field(fits):
    document = fits["counts"].to_dict()
    assert document["unit"] == "counts"
    assert document["field"] is None


def test_equality_sees_a_one_ulp_change(fits):
    fit = fits["ellipsoid"]
    offset = fit.offset.copy()
    offset[2] = np.nextafter(offset[2], np.inf)
    assert dataclasses.replace(fit, offset=offset) != fit
    assert dataclasses.replace(fit, converged=not fit.converged) != fit
    assert dataclasses.replace(fit, field=None) != fit
    assert dataclasses.replace(fit, covariance=None) != fit
    assert fit != fits["diagonal"]
    assert fit.__eq__("not a calibration") is NotImplemented


def test_apply_takes_one_reading_or_many(fits):
    fit = fits["ellipsoid"]
    reading = np.array([50_000.0, 10.0, -20.0])
    np.testing.assert_array_equal(fit.apply(reading), fit.apply(reading[None, :])[0])
    assert fit.apply(reading).shape == (3,)
    with pytest.raises(ValueError, match=r"Expected `raw` to have shape \(N, 3\)"):
        fit.apply(np.ones((4, 2)))


def edited(fit: ma.Intrinsic, **changes) -> str:
    """The fit's JSON with fields replaced (the value ... removes the field)."""
    document = fit.to_dict()
    for key, value in changes.items():
        if value is ...:
            del document[key]
        else:
            document[key] = value
    return json.dumps(document)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"converged": 1}, "'converged' must be true or false, got 1"),
        ({"converged": ...}, "missing the field 'converged'"),
        ({"field": "50000"}, "'field' must be a number, got '50000'"),
        ({"iterations": 2.0}, "'iterations' must be an integer"),
        ({"iterations": True}, "'iterations' must be an integer"),
        ({"coverage": None}, "'coverage' must be a number"),
        ({"model": "affine"}, "'model' is 'affine'; expected one of"),
        ({"matrix": [[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "must be symmetric"),
        ({"matrix": [[1.0, 0.0], [0.0, 1.0]]}, r"'matrix' has shape \(2, 2\)"),
        ({"offset": [1.0, "a", 2.0]}, "'offset' is not numeric"),
        ({"covariance": [[1.0]]}, r"'covariance' has shape \(1, 1\), expected \(9, 9\)"),
        ({"warnings": "none"}, "'warnings' must be a list of strings"),
        ({"sensor_name": 3}, "'sensor_name' must be a string"),
    ],
)
def test_malformed_fields_are_refused(fits, changes, message):
    with pytest.raises(ValueError, match=message):
        ma.Intrinsic.from_json(edited(fits["ellipsoid"], **changes))


@pytest.mark.parametrize(
    ("model", "matrix", "message"),
    [
        ("diagonal", [[1.0, 0.1, 0.0], [0.1, 1.0, 0.0], [0.0, 0.0, 1.0]], "must be diagonal"),
        ("sphere", [[1.0, 0.0, 0.0], [0.0, 1.1, 0.0], [0.0, 0.0, 1.0]], "multiple of the identity"),
    ],
)
def test_matrix_must_have_the_structure_of_its_model(fits, model, matrix, message):
    with pytest.raises(ValueError, match=message):
        ma.Intrinsic.from_json(edited(fits[model], matrix=matrix))


def test_other_types_and_versions_are_refused(fits, tmp_path):
    fit = fits["ellipsoid"]
    with pytest.raises(ValueError, match="holds a 'alignment', not an 'intrinsic'"):
        ma.Intrinsic.from_json(edited(fit, type="alignment"))
    with pytest.raises(ValueError, match=r"format_version 3.*upgrade magalign or refit"):
        ma.Intrinsic.from_json(edited(fit, format_version=3))
    path = tmp_path / "intrinsic.json"
    path.write_text(edited(fit, format_version="1"), encoding="utf-8")
    with pytest.raises(ValueError, match="format_version '1'"):
        ma.load(path)
