"""Every calibration file is checked on load against one schema; none can crash or corrupt.

One test per item of the calibration part of issue 10, named after it: the files that raised
a traceback (a list as ``type``, an integer of 400 digits, JSON nested 100,000 deep), the files
that loaded and then corrupted data (a singular or huge matrix, a rotation that is none, text
or booleans in a matrix, out-of-range figures, wrong ``parameter_names`` or ``direction``,
positions of two numbers, duplicate keys), a calibration with a UTF-8 BOM, the message of a
missing ``format_version``, and the optional fields of recent work. The schema and the tables of
``docs/calibration-format.md`` are checked to agree, and a property test mutates valid files
field by field: each must load into a calibration whose corrections are finite, or be refused
with a ValueError.
"""

from __future__ import annotations

import copy
import json
import math
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import magalign as ma
from magalign._validation import LARGEST_VALUE
from magalign.calibration import document as document_module
from magalign.calibration.document import check_header
from magalign.calibration.schema import (
    ALIGNMENT,
    ARRAY_CALIBRATION,
    INTRINSIC,
    MAX_GAIN,
    MAX_MATRIX_CONDITION,
    READING_RANGE,
    ROTATION_TOLERANCE,
    SCHEMAS,
    DocumentSchema,
    FormatVersion,
    markdown_rows,
    version_rows,
)
from magalign.cli import main
from magalign.estimators.long_run import FEW_BATCHES, UNORDERED
from magalign.io.sources import LARGEST_VALUE as SOURCE_LARGEST_VALUE

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "tests" / "malformed"
FORMAT_DOC = ROOT / "docs" / "calibration-format.md"
GOOD_ALIGNMENT: dict[str, Any] = json.loads((CORPUS / "good-cal.json").read_text("utf-8"))
ROTATION_NAMES = ["alpha", "beta", "gamma"]


@pytest.fixture(scope="module")
def alignment_document() -> dict[str, Any]:
    """A fit's document with every field, optional ones included."""
    sim = ma.simulate(400, noise=1.0, offset=[5.0, -3.0, 2.0], rng=60)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.MisfitWarning)  # Table 1's matrix is no rotation
        fit = ma.fit_alignment(sim.reference, sim.sensor, model="affine", method="lstsq")
    document = fit.to_dict()
    document.update(reference_name="s1", sensor_name="s2", loss="huber", n_outliers=0)
    return document


@pytest.fixture(scope="module")
def intrinsic_document() -> dict[str, Any]:
    rng = np.random.default_rng(61)
    u = rng.standard_normal((400, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    raw = 50_000.0 * u @ np.diag([1.01, 0.98, 1.02]) + [120.0, -300.0, 45.0]
    raw += rng.normal(0.0, 1.0, raw.shape)
    return ma.fit_intrinsic(raw, field=50_000.0, sensor_name="s2").to_dict()


@pytest.fixture(scope="module")
def array_document() -> dict[str, Any]:
    sim = ma.simulate_array(400, sensors=3, rng=62)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.CalibrationWarning)
        calibration = ma.fit_array(
            sim.readings, reference="s1", field=50_000.0, positions=sim.positions
        )
    return calibration.to_dict()


def edited(document: dict[str, Any], **changes: Any) -> dict[str, Any]:
    """A deep copy with fields replaced (``...`` removes the field)."""
    copied = copy.deepcopy(document)
    for key, value in changes.items():
        if value is ...:
            copied.pop(key, None)
        else:
            copied[key] = value
    return copied


def load_text(text: str, tmp_path: Path) -> Any:
    path = tmp_path / "calibration.json"
    path.write_text(text, encoding="utf-8")
    return ma.load(path)


def refused(document: dict[str, Any] | str, tmp_path: Path, message: str) -> None:
    """``document`` (or JSON text) is refused by load with ``message``, a regex."""
    text = document if isinstance(document, str) else json.dumps(document)
    with pytest.raises(ValueError, match=message):
        load_text(text, tmp_path)


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line_refusal(code: int, err: str) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    assert err.count("\n") == 1, err
    assert err.endswith("\n"), err


def cli_refuses(
    document: dict[str, Any] | str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> str:
    """``magalign apply`` with the calibration exits 2 with one line and writes nothing."""
    path = tmp_path / "cli.json"
    path.write_text(document if isinstance(document, str) else json.dumps(document), "utf-8")
    out = tmp_path / "out.csv"
    code, _, err = run(["apply", str(CORPUS / "good.csv"), "-c", str(path), "-o", str(out)], capsys)
    assert_one_line_refusal(code, err)
    assert not out.exists()
    return err


# --- Tracebacks ----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", [["alignment"], {"alignment": 1}, 1, None])
def test_type_given_as_a_list_or_an_object_is_refused_in_one_line(kind, tmp_path, capsys):
    document = edited(GOOD_ALIGNMENT, type=kind)
    refused(document, tmp_path, r"Calibration field 'type' must be a string")
    with pytest.raises(ValueError, match=r"'type' must be a string"):
        ma.Alignment.from_json(json.dumps(document))
    assert "'type' must be a string" in cli_refuses(document, tmp_path, capsys)


@pytest.mark.parametrize("field", ["matrix", "n_samples", "condition_number", "covariance"])
def test_integer_of_400_digits_is_refused_naming_its_field(field, tmp_path, capsys):
    text = json.dumps(GOOD_ALIGNMENT)
    document = json.loads(text)
    value = document[field]
    while isinstance(value, list):  # the first entry of an array
        value = value[0]
    spelled = json.dumps(value)
    start = text.index(f'"{field}": ')
    at = text.index(spelled, start)
    text = text[:at] + "7" * 400 + text[at + len(spelled) :]
    refused(text, tmp_path, rf"Calibration field '{field}' holds an integer of 400 digits")
    assert "integer of 400 digits" in cli_refuses(text, tmp_path, capsys)


def test_json_nested_100000_deep_is_refused(tmp_path, capsys):
    deep = "[" * 100_000 + "]" * 100_000
    for text in (deep, '{"type": "alignment", "notes": ' + deep + "}"):
        refused(text, tmp_path, r"nests arrays or objects more than 32 deep")
        with pytest.raises(ValueError, match=r"more than 32 deep"):
            ma.Alignment.from_json(text)
    assert "more than 32 deep" in cli_refuses(deep, tmp_path, capsys)
    code, out, err = run(["info", str(tmp_path / "cli.json")], capsys)
    assert_one_line_refusal(code, err)
    assert out == ""


def test_brackets_inside_strings_are_not_nesting(tmp_path):
    document = edited(GOOD_ALIGNMENT, warnings=["[[[[{{{{" * 100, '\\"[[[' * 50])
    loaded = load_text(json.dumps(document), tmp_path)
    assert loaded.warnings == tuple(document["warnings"])


# --- Calibrations that corrupted data ------------------------------------------------------


@pytest.mark.parametrize(
    ("matrix", "message"),
    [
        ([[0.0] * 3] * 3, r"'matrix' is zero or nearly"),
        ([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [-1.0, -2.0, -3.0]], r"'matrix' is of rank 1"),
        ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]], r"'matrix' is of rank 2"),
        ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1e-9]], r"nearly singular"),
        ([[1e-13, 0.0, 0.0], [0.0, 1e-13, 0.0], [0.0, 0.0, 1e-13]], r"'matrix' is zero or nearly"),
    ],
    ids=["zero", "rank-1", "rank-2", "nearly-singular", "all-but-zero"],
)
def test_zero_rank1_or_rank2_matrix_is_refused(matrix, message, tmp_path, capsys):
    document = edited(GOOD_ALIGNMENT, matrix=matrix)
    refused(document, tmp_path, message)
    assert re.search(message, cli_refuses(document, tmp_path, capsys))


def test_zero_intrinsic_matrix_in_an_array_calibration_is_refused(array_document, tmp_path, capsys):
    document = copy.deepcopy(array_document)
    document["intrinsics"]["s2"]["matrix"] = [[0.0] * 3] * 3
    message = r"In intrinsics\['s2'\]: Calibration field 'matrix' is zero or nearly"
    refused(document, tmp_path, message)
    assert re.search(message, cli_refuses(document, tmp_path, capsys))


@pytest.mark.parametrize("scale", [1e308, 1e13])
def test_matrix_times_1e308_is_refused(scale, tmp_path, capsys):
    document = edited(GOOD_ALIGNMENT, matrix=(np.array(GOOD_ALIGNMENT["matrix"]) * scale).tolist())
    refused(document, tmp_path, r"'matrix' holds an entry of magnitude .*beyond any sensor's gain")
    assert "beyond any sensor's gain" in cli_refuses(document, tmp_path, capsys)


def test_matrix_rule_keeps_every_correction_of_the_unit_range_finite(tmp_path):
    # The extreme matrix the rule admits (entries at MAX_GAIN, condition at the limit) and the
    # extreme offset, applied to the largest reading of the range: finite, as documented, and
    # the largest a fit reads lies within that range.
    assert READING_RANGE > SOURCE_LARGEST_VALUE
    rotation = ma.euler_to_matrix(0.3, -0.2, 0.1)
    gains = np.array([1.0, 1.0, 2.0 / MAX_MATRIX_CONDITION]) * MAX_GAIN / 3.0
    matrix = rotation @ np.diag(gains) @ rotation.T
    document = edited(
        GOOD_ALIGNMENT,
        model="affine",
        matrix=matrix.tolist(),
        offset=[-LARGEST_VALUE, LARGEST_VALUE, -LARGEST_VALUE],
        parameter_names=list(ma.PARAMETER_NAMES["affine"]),
        covariance=None,
    )
    alignment = load_text(json.dumps(document), tmp_path)
    readings = np.array([[1.0, -1.0, 1.0]]) * READING_RANGE
    corrected = alignment.apply(readings)
    assert np.isfinite(corrected).all()
    assert np.isfinite(np.sum(corrected**2))  # its magnitude too
    # And through an array: an alignment times an intrinsic matrix, both at the limit.
    twice = alignment.apply(readings @ matrix.T)
    assert np.isfinite(twice).all()
    assert np.isfinite(np.sum(twice**2))


@pytest.mark.parametrize(
    ("matrix", "message"),
    [
        ([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], r"is not a rotation"),
        ((1.01 * ma.euler_to_matrix(0.1, 0.2, 0.3)).tolist(), r"is not a rotation"),
        ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]], r"a reflection"),
        ((-np.eye(3)).tolist(), r"a reflection"),
    ],
    ids=["sheared", "scaled", "reflection", "inversion"],
)
def test_rotation_model_with_a_matrix_that_is_not_a_rotation_is_refused(
    matrix, message, tmp_path, capsys
):
    document = edited(
        GOOD_ALIGNMENT, model="rotation", matrix=matrix, parameter_names=ROTATION_NAMES,
        covariance=None,
    )  # fmt: skip
    refused(document, tmp_path, rf"'matrix' of a 'rotation' model .*{message}")
    assert re.search(message, cli_refuses(document, tmp_path, capsys))


def test_rotation_typed_with_7_significant_digits_is_within_the_tolerance(tmp_path):
    rotation = ma.euler_to_matrix(0.4, -1.1, 2.0)
    typed = [[float(f"{value:.7g}") for value in row] for row in rotation]
    departure = np.abs(np.array(typed).T @ np.array(typed) - np.eye(3)).max()
    assert 0.0 < departure < ROTATION_TOLERANCE
    document = edited(
        GOOD_ALIGNMENT, model="rotation", matrix=typed, parameter_names=ROTATION_NAMES,
        covariance=None,
    )  # fmt: skip
    assert load_text(json.dumps(document), tmp_path).model == "rotation"


@pytest.mark.parametrize(
    ("entry", "shown"),
    [("1", "'1'"), (True, "true"), (False, "false"), (None, "null"), ({"x": 1}, "an object")],
)
def test_strings_or_booleans_in_matrix_are_refused(entry, shown, tmp_path, capsys):
    matrix = copy.deepcopy(GOOD_ALIGNMENT["matrix"])
    matrix[1][1] = entry
    document = edited(GOOD_ALIGNMENT, matrix=matrix)
    message = rf"Calibration field 'matrix' is not numeric: it holds {re.escape(shown)}"
    refused(document, tmp_path, message)
    assert re.search(message, cli_refuses(document, tmp_path, capsys))


@pytest.mark.parametrize(
    ("spelled", "message"),
    [
        ("NaN", r"must be a finite number, got nan"),
        ("Infinity", r"must be a finite number, got inf"),
        ("1e999", r"must be a finite number, got inf"),
        ("0.5", r"must be >= 1, got 0\.5"),
        ("-3", r"must be >= 1, got -3"),
        ('"2"', r"must be a number, got '2'"),
        ("true", r"must be a number, got true"),
    ],
)
def test_nan_or_out_of_range_condition_number_is_refused(spelled, message, tmp_path):
    text = json.dumps(edited(GOOD_ALIGNMENT, condition_number="@"))
    refused(text.replace('"@"', spelled), tmp_path, rf"'condition_number' {message}")


@pytest.mark.parametrize(
    ("spelled", "message"),
    [
        ("NaN", r"must be a finite number, got nan"),
        ("-0.1", r"must be from 0 to 1, got -0\.1"),
        ("1.5", r"must be from 0 to 1, got 1\.5"),
        ('"0.5"', r"must be a number, got '0\.5'"),
    ],
)
def test_nan_or_out_of_range_excitation_ratio_is_refused(spelled, message, tmp_path):
    text = json.dumps(edited(GOOD_ALIGNMENT, excitation_ratio="@"))
    refused(text.replace('"@"', spelled), tmp_path, rf"'excitation_ratio' {message}")
    for ratio in (0.0, 1.0, 0.5):  # the range includes both ends
        load_text(json.dumps(edited(GOOD_ALIGNMENT, excitation_ratio=ratio)), tmp_path)


@pytest.mark.parametrize(
    "names",
    [
        list(reversed(ma.PARAMETER_NAMES["linear"])),
        list(ma.PARAMETER_NAMES["affine"]),
        ROTATION_NAMES,
        [],
        ["h11"] * 9,
    ],
    ids=["reversed", "another-models", "rotations", "empty", "repeated"],
)
def test_parameter_names_other_than_the_models_are_refused(names, intrinsic_document, tmp_path):
    refused(
        edited(GOOD_ALIGNMENT, parameter_names=names),
        tmp_path,
        r"'parameter_names' is .*; model 'linear' has \['h11'",
    )
    refused(
        edited(intrinsic_document, parameter_names=names),
        tmp_path,
        r"'parameter_names' is .*; model 'ellipsoid' has \['o1'",
    )
    refused(edited(GOOD_ALIGNMENT, parameter_names=...), tmp_path, "missing the field")


@pytest.mark.parametrize(
    "direction",
    ["sensor = matrix @ reference + offset", "", "reference = matrix @ sensor + offset "],
)
def test_direction_other_than_the_types_formula_is_refused(
    direction, intrinsic_document, array_document, tmp_path
):
    for document in (GOOD_ALIGNMENT, intrinsic_document, array_document):
        expected = re.escape(repr(document["direction"]))
        refused(
            edited(document, direction=direction),
            tmp_path,
            rf"Calibration field 'direction' is {re.escape(repr(direction))}; expected {expected}",
        )
        refused(edited(document, direction=...), tmp_path, "missing the field 'direction'")


@pytest.mark.parametrize(
    ("position", "message"),
    [
        ([0.5, 0.0], r"positions\['s2'\] has shape \(2,\), expected \(3,\)"),
        ([0.5, 0.0, 0.0, 1.0], r"positions\['s2'\] has shape \(4,\), expected \(3,\)"),
        ([[0.5, 0.0, 0.0]], r"positions\['s2'\] has shape \(1, 3\), expected \(3,\)"),
        (["0.5", 0.0, 0.0], r"positions\['s2'\] is not numeric: it holds '0\.5'"),
        ("here", r"positions\['s2'\] has shape \(\), expected \(3,\)"),
        ([1e61, 0.0, 0.0], r"positions\['s2'\] holds a coordinate beyond 1e\+60 m"),
    ],
)
def test_positions_with_two_numbers_are_refused(position, message, array_document, tmp_path):
    document = copy.deepcopy(array_document)
    document["positions"]["s2"] = position
    refused(document, tmp_path, message)
    document = copy.deepcopy(array_document)
    document["positions"]["s9"] = [0.0, 0.0, 1.0]
    refused(document, tmp_path, r"a position of 's9', which is none of its sensors")
    text = json.dumps(array_document).replace('"s2": [', '"s2": [NaN, ', 1)
    refused(text, tmp_path, r"positions\['s2'\] (has shape|holds a non-finite)")


def test_duplicate_json_keys_are_refused_naming_the_key(array_document, tmp_path, capsys):
    text = json.dumps(GOOD_ALIGNMENT).replace(
        '"matrix": ', '"matrix": [[2, 0, 0], [0, 2, 0], [0, 0, 2]], "matrix": ', 1
    )
    refused(text, tmp_path, r"has the key 'matrix' twice in one object")
    assert "the key 'matrix' twice" in cli_refuses(text, tmp_path, capsys)
    # In a nested document too.
    text = json.dumps(array_document).replace('"field": ', '"field": 1.0, "field": ', 1)
    refused(text, tmp_path, r"has the key 'field' twice in one object")
    with pytest.raises(ValueError, match=r"the key 'model' twice"):
        ma.Alignment.from_json(json.dumps(GOOD_ALIGNMENT).replace('"model"', '"model": 1, "model"'))


# --- Every field, one schema ---------------------------------------------------------------

# A value of the wrong JSON type for each kind of field.
WRONG_TYPE: dict[str, Any] = {
    "string": 5,
    "integer": 1.5,
    "number": "1",
    "boolean": 1,
    "numbers": "x",
    "strings": [1],
    "object": [],
}


def _documents(alignment: dict, intrinsic: dict, array: dict) -> list[tuple[Any, dict]]:
    return [(ALIGNMENT, alignment), (INTRINSIC, intrinsic), (ARRAY_CALIBRATION, array)]


def test_every_field_of_every_type_is_checked_against_the_schema(
    alignment_document, intrinsic_document, array_document, tmp_path
):
    checked = 0
    for schema, document in _documents(alignment_document, intrinsic_document, array_document):
        # A document of the first version: every field but those later versions add.
        assert set(document) == {field.name for field in schema.fields} - _later(schema)
        load_text(json.dumps(document), tmp_path)  # the valid document loads
        for field in schema.fields:
            wrong = edited(document, **{field.name: WRONG_TYPE[field.kind]})
            with pytest.raises(ValueError, match=rf"{field.name}"):
                load_text(json.dumps(wrong), tmp_path)
            if not field.null:
                with pytest.raises(ValueError, match=rf"{field.name}"):
                    load_text(json.dumps(edited(document, **{field.name: None})), tmp_path)
            removed = json.dumps(edited(document, **{field.name: ...}))
            if field.required:
                with pytest.raises(ValueError, match=rf"missing the field '{field.name}'|`"):
                    load_text(removed, tmp_path)
            else:
                load_text(removed, tmp_path)  # older files lack it
            if field.minimum is not None and field.kind in ("number", "integer"):
                below = field.minimum - (1 if field.kind == "integer" else 0.5)
                with pytest.raises(ValueError, match=rf"'{field.name}' must be"):
                    load_text(json.dumps(edited(document, **{field.name: below})), tmp_path)
            checked += 1
    assert checked == sum(len(schema.fields) for schema in SCHEMAS.values())


def _later(schema: DocumentSchema) -> set[str]:
    """The fields a schema's versions after its first add."""
    return {name for version in schema.versions[1:] for name in version.adds}


def _doc_tables(text: str) -> dict[str, list[str]]:
    """The first four cells of each row of each type's field table in the documentation."""
    tables: dict[str, list[str]] = {}
    kind = None
    for line in text.splitlines():
        heading = re.match(r'## `type: "(\w+)"`', line)
        if heading:
            kind = heading.group(1)
            continue
        if kind and line.startswith("| `"):
            cells = [cell.strip() for cell in line.strip("|").split(" | ")]
            tables.setdefault(kind, []).append("| " + " | ".join(cells[:4]) + " |")
    return tables


def test_docs_field_tables_are_the_schema():
    tables = _doc_tables(FORMAT_DOC.read_text(encoding="utf-8"))
    assert set(tables) == set(SCHEMAS)
    for kind, schema in SCHEMAS.items():
        expected = [row.replace("|  |", "| |") for row in markdown_rows(schema)]
        documented = [row.replace("|  |", "| |") for row in tables[kind]]
        assert documented == expected, (
            f"docs/calibration-format.md's table of {kind!r} is not the schema; its first four "
            "columns should read:\n" + "\n".join(markdown_rows(schema))
        )


def test_docs_versions_table_is_the_schema():
    text = FORMAT_DOC.read_text(encoding="utf-8")
    table = re.search(r"\| type \| format_version \|.*?\n\|[-|]+\|\n((?:\|.*\n)+)", text)
    assert table is not None, "docs/calibration-format.md has no table of versions"
    documented = [row.replace("|  |", "| |") for row in table.group(1).splitlines()]
    expected = [row for schema in SCHEMAS.values() for row in version_rows(schema)]
    assert documented == [row.replace("|  |", "| |") for row in expected], "\n".join(expected)


def test_the_version_of_a_document_is_the_newest_whose_fields_it_gives():
    schema = DocumentSchema(
        type="example",
        fields=(),
        parameters={},
        versions=(FormatVersion(1), FormatVersion(2, ("a",), "a"), FormatVersion(3, ("b", "c"))),
    )
    assert schema.reads == (1, 2, 3)
    assert schema.version == 3
    assert schema.version_of({}) == 1
    assert schema.version_of({"a": None, "b": None}) == 1  # null is not given
    assert schema.version_of({"a": 0.0}) == 2
    assert schema.version_of({"c": "x"}) == 3
    assert schema.version_of({"a": 1, "b": 1}) == 3
    schema.check_version(2, {"a": 1})
    with pytest.raises(ValueError, match=r"format_version 1 but gives 'a'.*set format_version 2"):
        schema.check_version(1, {"a": 1})
    with pytest.raises(ValueError, match=r"format_version 2 but gives 'c', which only format_v"):
        schema.check_version(2, {"a": 1, "c": 1})
    with pytest.raises(ValueError, match=r"format_version 3 but gives none of 'b', 'c'"):
        schema.check_version(3, {"a": 1})


def test_only_the_alignment_and_the_intrinsic_have_a_version_2(array_document, tmp_path):
    assert ALIGNMENT.reads == INTRINSIC.reads == (1, 2)
    assert ARRAY_CALIBRATION.reads == (1,)
    assert ma.ArrayCalibration.FORMAT_VERSIONS == (1,)
    assert array_document["format_version"] == 1
    refused(
        edited(array_document, format_version=2),
        tmp_path,
        r"reads 'array_calibration' "
        r"version 1: upgrade magalign or refit",
    )


def test_a_version_1_file_still_loads_and_a_version_1_reader_reads_it():
    # good-cal.json was written before version 2 existed.
    assert GOOD_ALIGNMENT["format_version"] == 1
    assert check_header(GOOD_ALIGNMENT, versions=(1,)) is GOOD_ALIGNMENT
    assert ma.Alignment.from_dict(GOOD_ALIGNMENT).format_version == 1


def test_the_documented_example_loads():
    text = FORMAT_DOC.read_text(encoding="utf-8")
    example = re.search(r"### Example\n.*?```json\n(.*?)```", text, re.DOTALL)
    assert example is not None
    alignment = ma.Alignment.from_json(example.group(1))
    assert alignment.model == "rotation"


def test_unknown_fields_are_ignored(tmp_path):
    # A later magalign may add optional fields without changing the version.
    document = edited(GOOD_ALIGNMENT, temperature_model={"kind": "linear"}, notes=[1, 2])
    assert load_text(json.dumps(document), tmp_path) == load_text(
        json.dumps(GOOD_ALIGNMENT), tmp_path
    )


def test_offset_of_a_model_without_offset_is_refused(tmp_path):
    refused(
        edited(GOOD_ALIGNMENT, offset=[1.0, 0.0, 0.0]),
        tmp_path,
        r"'offset' is not zero, but model 'linear' has no offset",
    )


@pytest.mark.parametrize(
    "matrix",
    [
        -np.eye(3),
        np.diag([1.0, -1.0, 1.0]),
        np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0, 0, 1]]),
    ],
    ids=["negative", "one-negative-gain", "indefinite"],
)
def test_intrinsic_matrix_must_be_positive_definite(matrix, intrinsic_document, tmp_path):
    refused(
        edited(intrinsic_document, matrix=matrix.tolist()), tmp_path, r"must be positive definite"
    )


def test_array_parts_must_agree(array_document, tmp_path):
    cases = []
    document = copy.deepcopy(array_document)
    document["alignments"]["s1"] = copy.deepcopy(document["alignments"]["s2"])
    cases.append((document, r"an alignment of its reference 's1'"))
    document = copy.deepcopy(array_document)
    document["alignments"]["s7"] = copy.deepcopy(document["alignments"]["s2"])
    cases.append((document, r"an alignment of 's7' but no intrinsic calibration of it"))
    document = copy.deepcopy(array_document)
    document["alignments"]["s2"]["sensor_name"] = "s3"
    cases.append((document, r"alignments\['s2'\] is of sensor 's3'"))
    document = copy.deepcopy(array_document)
    document["alignments"]["s2"]["reference_name"] = "s3"
    cases.append((document, r"alignments\['s2'\] is to sensor 's3'"))
    document = copy.deepcopy(array_document)
    document["intrinsics"]["s3"]["sensor_name"] = "s2"
    cases.append((document, r"intrinsics\['s3'\] is of sensor 's2'"))
    document = copy.deepcopy(array_document)
    document["intrinsics"]["s3"]["unit"] = "uT"
    cases.append((document, r"in several units \(nT, uT\)"))
    document = copy.deepcopy(array_document)
    document["intrinsics"]["s3"]["field"] = None
    cases.append((document, r"some to a field, some to unit magnitude"))
    document = copy.deepcopy(array_document)
    del document["alignments"]["s3"]
    cases.append((document, r"no alignment of s3"))
    cases.append((edited(array_document, reference="s9"), r"no intrinsic calibration of 's9'"))
    cases.append((edited(array_document, intrinsics={}), r"'intrinsics' must not be empty"))
    for document, message in cases:
        refused(document, tmp_path, message)


def test_file_larger_than_the_limit_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(document_module, "MAX_BYTES", 1000)
    refused(json.dumps(GOOD_ALIGNMENT), tmp_path, r"is larger than 1,000 bytes; no calibration is")


# --- BOM, format_version, the optional fields -------------------------------------------


def test_calibration_with_a_utf8_bom_is_accepted(tmp_path, capsys):
    text = (CORPUS / "good-cal.json").read_text(encoding="utf-8")
    path = tmp_path / "bom.json"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode("utf-8"))
    assert ma.load(path) == ma.Alignment.from_json(text)
    assert ma.Alignment.from_json("\ufeff" + text) == ma.Alignment.from_json(text)
    code, out, err = run(["info", str(path)], capsys)
    assert (code, err) == (0, "")
    assert "alignment" in out
    out_csv = tmp_path / "out.csv"
    code, _, err = run(
        ["apply", str(CORPUS / "good.csv"), "-c", str(path), "-o", str(out_csv)], capsys
    )
    assert code == 0, err
    assert out_csv.exists()
    # The truth file of a simulation, which info reads as it reads a calibration.
    truth = tmp_path / "truth.json"
    truth.write_bytes(b"\xef\xbb\xbf" + (CORPUS / "simulation-truth.json").read_bytes())
    code, out, err = run(["info", str(truth)], capsys)
    assert (code, err) == (0, "")
    assert "simulation_truth" in out
    # Only one: a second BOM is no whitespace of JSON.
    path.write_bytes(b"\xef\xbb\xbf\xef\xbb\xbf" + text.encode("utf-8"))
    with pytest.raises(ValueError, match="not valid JSON"):
        ma.load(path)


def test_missing_format_version_says_it_is_missing_not_upgrade(
    intrinsic_document, tmp_path, capsys
):
    for document in (GOOD_ALIGNMENT, intrinsic_document):
        missing = edited(document, format_version=...)
        with pytest.raises(ValueError, match=r"no `format_version` field") as refusal:
            load_text(json.dumps(missing), tmp_path)
        assert "not a magalign calibration, or was edited" in str(refusal.value)
        assert "upgrade" not in str(refusal.value)
    err = cli_refuses(edited(GOOD_ALIGNMENT, format_version=...), tmp_path, capsys)
    assert "no `format_version` field" in err
    assert "upgrade" not in err
    # Only a newer version asks for an upgrade.
    refused(edited(GOOD_ALIGNMENT, format_version=3), tmp_path, r"upgrade magalign or refit")
    refused(edited(GOOD_ALIGNMENT, format_version=2), tmp_path, r"gives none of 'current_name'")
    for version in (0, -1, 1.0, True, "1"):
        with pytest.raises(ValueError, match=r"format_version") as refusal:
            load_text(json.dumps(edited(GOOD_ALIGNMENT, format_version=version)), tmp_path)
        assert "upgrade" not in str(refusal.value)


NEW_FIELDS = (
    "covariance_kind",
    "effective_samples",
    "field_rms",
    "reference_noise",
    "sensor_noise",
    "noise_ratio",
    "noise_model",
    "loss",
    "n_outliers",
    "excitation_ratio",
)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("covariance_kind", 3, r"must be a string"),
        ("covariance_kind", "sometimes", r"is 'sometimes'; expected \"independent\""),
        ("effective_samples", -1.0, r"must be >= 0"),
        ("effective_samples", "many", r"must be a number"),
        ("field_rms", -5.0, r"must be >= 0"),
        ("reference_noise", float("nan"), r"must be a finite number"),
        ("sensor_noise", [1.0], r"must be a number, got an array"),
        ("noise_ratio", -1.0, r"must be >= 0 or 'inf', got -1\.0"),
        ("noise_ratio", "Inf", r"must be a number or 'inf', got 'Inf'"),
        ("noise_ratio", float("inf"), r"must be a finite number or 'inf'"),
        ("noise_model", "guessed", r"is 'guessed'; expected one of 'measured'"),
        ("loss", "cauchy", r"is 'cauchy'; expected one of 'huber', 'tukey'"),
        ("n_outliers", -2, r"must be >= 0"),
        ("n_outliers", 2.5, r"must be an integer"),
        ("excitation_ratio", 2, r"must be from 0 to 1"),
    ],
)
def test_new_fields_are_optional_but_typed_and_range_checked(field, value, message, tmp_path):
    document = edited(
        GOOD_ALIGNMENT, **{name: ... for name in NEW_FIELDS if name in GOOD_ALIGNMENT}
    )
    old = load_text(json.dumps(document), tmp_path)  # a file written before them loads
    assert old.covariance_kind == "independent"
    assert (old.noise_ratio, old.effective_samples, old.excitation_ratio) == (None, None, None)
    text = json.dumps(edited(document, **{field: value}))
    refused(text, tmp_path, rf"Calibration field '{field}' {message}")


def test_noise_ratio_inf_and_nulls_are_accepted(tmp_path):
    loaded = load_text(json.dumps(edited(GOOD_ALIGNMENT, noise_ratio="inf")), tmp_path)
    assert math.isinf(loaded.noise_ratio)
    nulls = {name: None for name in NEW_FIELDS}
    loaded = load_text(json.dumps(edited(GOOD_ALIGNMENT, **nulls)), tmp_path)
    assert loaded.covariance_kind == "independent"


@pytest.mark.parametrize(
    "kind",
    [
        "independent",
        UNORDERED,
        FEW_BATCHES,
        "jackknife over 12 batches",
        "first order, scaled by the long-run factor 3.21 of 40 batches",
        "first order, scaled by the long-run factor 1.2e+03 of 8 batches",
    ],
)
def test_covariance_kind_accepts_every_kind_the_estimators_write(kind, tmp_path):
    loaded = load_text(json.dumps(edited(GOOD_ALIGNMENT, covariance_kind=kind)), tmp_path)
    assert loaded.covariance_kind == kind


def test_files_written_by_fit_simulate_and_demo_load_bit_identically(tmp_path, capsys):
    recording, truth = tmp_path / "rec.csv", tmp_path / "truth.json"
    steps = [
        ["simulate", "-o", str(recording), "--samples", "600", "--sensors", "3",
         "--truth", str(truth)],
        ["fit", str(recording), "--reference", "s1", "--sensor", "s2",
         "-o", str(tmp_path / "pair.json")],
        ["fit", str(recording), "--reference", "s1", "--sensor", "s3", "--model", "rotation",
         "-o", str(tmp_path / "rotation.json")],
        ["fit", str(recording), "--array", "-o", str(tmp_path / "array.json")],
        ["demo", "--out", str(tmp_path / "demo"), "--samples", "300"],
    ]  # fmt: skip
    for argv in steps:
        code, _, err = run(argv, capsys)
        assert code == 0, err
    written = [tmp_path / "pair.json", tmp_path / "rotation.json", tmp_path / "array.json"]
    written += sorted((tmp_path / "demo").glob("*.json"))
    assert len(written) >= 4
    for path in written:
        text = path.read_text(encoding="utf-8")
        loaded = ma.load(path)
        assert loaded.to_json() == text, path.name  # every value, bit for bit
        code, _, err = run(["info", str(path)], capsys)
        assert (code, err) == (0, ""), path.name
    code, _, err = run(["info", str(truth)], capsys)
    assert (code, err) == (0, "")


# --- No mutation crashes or corrupts -------------------------------------------------------

json_leaves = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats()
    | st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 1e13, 1e-13, 1.0, 2.0])
    | st.text(max_size=5)
    | st.sampled_from(["inf", "nT", "rotation", "linear", "s1", "s2"])
)
json_values = st.recursive(
    json_leaves,
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=3), children, max_size=3)
    ),
    max_leaves=12,
)


def _paths(value: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path to a value inside a JSON document."""
    found = [prefix] if prefix else []
    if isinstance(value, dict):
        for key, item in value.items():
            found += _paths(item, (*prefix, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            found += _paths(item, (*prefix, index))
    return found


def _replace(document: Any, path: tuple, value: Any) -> Any:
    copied = copy.deepcopy(document)
    holder = copied
    for key in path[:-1]:
        holder = holder[key]
    if value is ...:
        del holder[path[-1]]
    else:
        holder[path[-1]] = value
    return copied


@pytest.fixture(scope="module")
def valid_documents(alignment_document, intrinsic_document, array_document) -> list[dict[str, Any]]:
    return [GOOD_ALIGNMENT, alignment_document, intrinsic_document, array_document]


@given(data=st.data())
def test_no_mutated_calibration_crashes_or_corrupts(valid_documents, data, tmp_path_factory):
    document = data.draw(st.sampled_from(valid_documents))
    for _ in range(data.draw(st.integers(min_value=1, max_value=3))):
        path = data.draw(st.sampled_from(_paths(document)))
        removable = isinstance(path[-1], str)
        value = data.draw(json_values | (st.just(...) if removable else st.nothing()))
        document = _replace(document, path, value)
    text = json.dumps(document)  # NaN and Infinity as Python writes them
    folder = tmp_path_factory.mktemp("mutated")
    try:
        calibration = load_text(text, folder)
    except ValueError as error:
        message = str(error)
    else:
        message = None
    if message is not None:
        assert "\n" not in message  # one line
        return
    # Loaded: its corrections of any reading of the unit range are finite.
    readings = np.random.default_rng(63).uniform(-1.0, 1.0, (20, 3)) * np.array(
        [[1.0], [1e3], [1e30], [READING_RANGE]] * 5
    )
    if isinstance(calibration, ma.ArrayCalibration):
        corrected = calibration.apply({name: readings for name in calibration.sensors})
        assert all(np.isfinite(values).all() for values in corrected.values())
    else:
        assert np.isfinite(calibration.apply(readings)).all()


def test_the_schema_knows_every_attitude_convention_and_frame():
    # The schema sits below magalign.attitude and repeats its conventions: they must agree.
    from magalign import attitude
    from magalign.calibration import schema

    assert schema.ATTITUDE_CONVENTIONS == attitude.ATTITUDE_CONVENTIONS
    assert schema.FRAMES == attitude.FRAMES
