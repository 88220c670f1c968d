"""The schema of calibration files: every field of every type, written once, checked on load.

Each calibration type has one :class:`DocumentSchema`, a table of :class:`Field` rows: the
field's name, its JSON type and shape, whether it is required, the values it may take (a
range, a list of choices, a constant) and, where one field's value depends on another's (a
rotation model's matrix must be a rotation), a rule in words with the function that checks it.
:func:`validate` reads a parsed document against its schema and returns the values converted
(arrays as ``float64``), or raises a one-line :class:`ValueError` that names the field.
``docs/calibration-format.md`` shows the same table (:func:`markdown_rows`); a test checks
that the two agree.

What the rules guard against is a file that loads and then corrupts the data it is applied
to. A calibration's matrices must be of full rank and of sane gain, so that applying it to any
reading of magnitude up to :data:`READING_RANGE` (1e74, beyond the largest a fit reads, about
8e73 in any unit) gives a finite result that still carries the reading: every entry at most
:data:`MAX_GAIN` in magnitude, the largest singular value at least :data:`MIN_GAIN`, and the
ratio of the largest singular value to the smallest at most :data:`MAX_MATRIX_CONDITION`.
Offsets are at most :data:`~magalign._validation.LARGEST_VALUE` (1e60) in magnitude. Then
``|matrix @ (reading - offset)|`` stays below ``3 * MAX_GAIN * 2 * READING_RANGE`` (about
1e87), and an array's alignment times an intrinsic matrix below about 1e99, far from float64's
1.8e308 (their squares too).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from magalign._validation import LARGEST_VALUE, SMALLEST_VALUE
from magalign.models import (
    INTERFERENCE_MODELS,
    INTERFERENCE_NAMES,
    INTRINSIC_MODELS,
    INTRINSIC_PARAMETER_NAMES,
    METHODS,
    NOISE_MODELS,
    PARAMETER_NAMES,
    ROBUST_LOSSES,
)
from magalign.units import UNITS

__all__ = [
    "ALIGNMENT",
    "ARRAY_CALIBRATION",
    "FIRST_VERSION",
    "INTRINSIC",
    "MAX_GAIN",
    "MAX_MATRIX_CONDITION",
    "MIN_GAIN",
    "READING_RANGE",
    "ROTATION_TOLERANCE",
    "SCHEMAS",
    "DocumentSchema",
    "Field",
    "FormatVersion",
    "HugeInteger",
    "describe",
    "markdown_rows",
    "numbers",
    "parse_integer",
    "require_sane_gain",
    "shown",
    "validate",
    "version_rows",
]

# The magnitude of the readings whose corrections the rules keep finite (module notes).
READING_RANGE = 1e74
# A sensor's gain between two units spans at most a few decades (counts of 0.1 nT read against
# tesla: 1e-10); 1e12 and 1e-12 are beyond any, and keep the products finite (module notes).
MAX_GAIN = 1e12
MIN_GAIN = 1e-12
# The largest delay a calibration may hold, samples (a day at 10 kHz).
MAX_DELAY_SAMPLES = 1e9
# The largest ratio of a matrix's singular values: a sensor whose gain along one direction is
# a millionth of that along another has no axis left there. The fits refuse far less (an
# intrinsic axis ratio above 100, an excitation ratio below 0.001).
MAX_MATRIX_CONDITION = 1e6
# A rotation matrix's ``HᵀH`` may differ from the identity by this much, entry by entry (the
# rotations the fits write are orthonormal to about 1e-15; a matrix typed with 7 significant
# digits stays within it). A 50,000 nT field is then scaled by at most 1e-6, 0.05 nT.
ROTATION_TOLERANCE = 1e-6
# Covariances are symmetric to rounding: |C_ij - C_ji| <= this * sqrt(C_ii C_jj).
_SYMMETRY_TOLERANCE = 1e-6
# Integers with more digits than int64 holds are no value of any calibration field.
_INT64_DIGITS = 19


class HugeInteger(float):
    """A JSON integer beyond int64, as read from a file: no calibration field can hold it.

    The parser (:func:`magalign.calibration.document.parse`) returns one in place of the
    integer, so that the field that holds it is named when it is refused; it behaves as the
    nearest float (possibly infinite) anywhere else.
    """

    digits: int

    def __new__(cls, text: str) -> HugeInteger:
        """The integer spelled ``text``, as the nearest float, remembering its digits."""
        value = super().__new__(cls, float(text))
        value.digits = len(text.lstrip("-"))
        return value

    def __repr__(self) -> str:
        return f"an integer of {self.digits} digits"


def parse_integer(text: str) -> int | HugeInteger:
    """A JSON integer: a Python int within int64, a :class:`HugeInteger` beyond."""
    if len(text.lstrip("-")) <= _INT64_DIGITS:
        value = int(text)
        if -(2**63) <= value < 2**63:
            return value
    return HugeInteger(text)


Check = Callable[[Any, Mapping[str, Any]], None]


@dataclass(frozen=True)
class Field:
    """One field of a calibration document.

    Attributes
    ----------
    name : str
        The JSON key.
    kind : str
        Its JSON type: ``"string"``, ``"integer"``, ``"number"``, ``"boolean"``,
        ``"numbers"`` (an array of numbers of :attr:`shape`), ``"strings"`` (an array of
        strings) or ``"object"``.
    required : bool
        Whether the key must be present (optional fields are absent in older files).
    null : bool
        Whether ``null`` is allowed.
    shape : tuple
        For ``"numbers"``: the lengths of the nested arrays; ``"P"`` stands for the number of
        the model's parameters.
    minimum, maximum : float or None
        Inclusive bounds of a number (of every entry of an array).
    above : bool
        Whether :attr:`minimum` itself is excluded.
    values : tuple
        The values allowed (one: a constant).
    words : tuple of str
        Strings a number field may hold in place of a number (``"inf"``).
    pattern : str or None
        A regular expression a string must match whole.
    nonempty : bool
        Whether a string or an object must not be empty.
    rule : str
        A further requirement in words, checked by :attr:`check`.
    check : callable or None
        ``check(value, values)`` raises :class:`ValueError` where the rule is broken;
        ``values`` holds the fields validated before this one.
    """

    name: str
    kind: str
    required: bool = True
    null: bool = False
    shape: tuple[int | str, ...] = ()
    minimum: float | None = None
    maximum: float | None = None
    above: bool = False
    values: tuple[Any, ...] = ()
    words: tuple[str, ...] = ()
    pattern: str | None = None
    nonempty: bool = False
    rule: str = ""
    check: Check | None = None


@dataclass(frozen=True)
class FormatVersion:
    """One ``format_version`` of a calibration type, and what it adds to the one before.

    A document is written with the lowest version that holds what it carries, so that a
    calibration that needs nothing new stays readable by every older magalign; and it is read
    only with that version, so that an older magalign, which ignores fields it does not know,
    never loads a calibration it would apply wrongly.

    Attributes
    ----------
    number : int
        The ``format_version``.
    adds : tuple of str
        The fields this version adds: a document of this version gives (not null) at least one
        of them, and a document of an earlier version none. Empty for a type's first version.
    meaning : str
        What the version adds, in words, for the documentation and the messages.
    """

    number: int
    adds: tuple[str, ...] = ()
    meaning: str = "the first version"


FIRST_VERSION = FormatVersion(1)
"""The first ``format_version`` of a type, which adds nothing."""


@dataclass(frozen=True)
class DocumentSchema:
    """The fields of one calibration type, in the order they are checked and documented.

    Attributes
    ----------
    type : str
        The ``type`` field's value.
    fields : tuple of Field
        Every field; those another depends on (``model``) come first.
    parameters : mapping of str to tuple of str
        The parameter names of each model (the order of ``covariance``); empty for a type
        without models.
    appended : mapping of str to tuple of str
        Parameter names appended after the model's where the field of that name is present
        and not null (an alignment's ``current_name``: the interference ``k1 k2 k3``).
    versions : tuple of FormatVersion
        The ``format_version`` values this magalign reads and writes, oldest first, each with
        the fields it adds (:meth:`version_of` says which one a document is written with).
    """

    type: str
    fields: tuple[Field, ...]
    parameters: Mapping[str, tuple[str, ...]]
    appended: Mapping[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    versions: tuple[FormatVersion, ...] = (FIRST_VERSION,)

    @property
    def version(self) -> int:
        """The newest ``format_version`` of the type."""
        return self.versions[-1].number

    @property
    def reads(self) -> tuple[int, ...]:
        """Every ``format_version`` of the type, oldest first."""
        return tuple(version.number for version in self.versions)

    def version_of(self, values: Mapping[str, Any]) -> int:
        """The ``format_version`` of a document of ``values``: the newest whose fields it gives.

        A field counts as given where it is present and not null; a document that gives none
        of any version's added fields is of the first version.
        """
        number = self.versions[0].number
        for version in self.versions[1:]:
            if any(values.get(name) is not None for name in version.adds):
                number = version.number
        return number

    def check_version(self, declared: int, values: Mapping[str, Any]) -> None:
        """Refuse a document whose ``format_version`` is not that of what it holds.

        Raises
        ------
        ValueError
            For a document of a version that gives a later version's fields (edited, or not
            magalign's), or of a later version that gives none of the fields it adds.
        """
        actual = self.version_of(values)
        if actual == declared:
            return
        if actual > declared:
            later = next(version for version in self.versions if version.number == actual)
            given = next(name for name in later.adds if values.get(name) is not None)
            raise ValueError(
                f"Calibration file has format_version {declared} but gives {given!r}, which only "
                f"format_version {actual} files hold ({later.meaning}): the file was edited, or "
                f"is not a magalign calibration; set format_version {actual} if it is meant, or "
                "refit."
            )
        claimed = next(version for version in self.versions if version.number == declared)
        fields = ", ".join(repr(name) for name in claimed.adds)
        raise ValueError(
            f"Calibration file has format_version {declared} but gives none of {fields}, which "
            f"every format_version {declared} file holds ({claimed.meaning}): the file was "
            f"edited, or is not a magalign calibration; a calibration without them has "
            f"format_version {actual}."
        )

    def parameter_names(self, values: Mapping[str, Any]) -> tuple[str, ...]:
        """The parameter names of a document from the fields validated so far."""
        names = tuple(self.parameters.get(values.get("model", ""), ()))
        for name, extra in self.appended.items():
            if values.get(name) is not None:
                names += extra
        return names


# --- Reading values -----------------------------------------------------------------------


def shown(value: Any) -> str:
    """A value as JSON spells it, for messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "an array"
    if isinstance(value, Mapping):
        return "an object"
    return repr(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _shape_of(value: Any, depth: int) -> tuple[int, ...]:
    dims: list[int] = []
    while isinstance(value, list | tuple) and len(dims) < depth:
        dims.append(len(value))
        value = value[0] if value else None
    return tuple(dims)


def numbers(name: str, value: Any, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """A field that must be a finite numeric array of ``shape`` (nested JSON arrays), as float64.

    Raises
    ------
    ValueError
        Naming the field, for another shape, a value that is no number (text, ``true``,
        ``null``), an integer beyond int64, or one that is not finite.
    """
    flat: list[float] = []
    # A part of a field (positions['s2']) is named as it is, a field by its quoted name.
    label = name if "[" in name else repr(name)

    def wrong_shape() -> ValueError:
        found = _shape_of(value, len(shape) + 1)
        if found == shape:
            return ValueError(
                f"Calibration field {label} is not a regular array of shape {shape} "
                "(rows of different lengths)."
            )
        return ValueError(f"Calibration field {label} has shape {found}, expected {shape}.")

    # Iterative, one level per dimension: nothing deeper than ``shape`` is ever visited.
    level: list[Any] = [value]
    for length in shape:
        following: list[Any] = []
        for item in level:
            if not isinstance(item, list | tuple) or len(item) != length:
                raise wrong_shape()
            following.extend(item)
        level = following
    for item in level:
        if isinstance(item, list | tuple):
            raise wrong_shape()
        if not _is_number(item):
            raise ValueError(f"Calibration field {label} is not numeric: it holds {shown(item)}.")
        if isinstance(item, HugeInteger):
            raise ValueError(
                f"Calibration field {label} holds {item!r}, beyond any value it can take."
            )
        flat.append(float(item))
    array = np.array(flat, dtype=np.float64).reshape(shape)
    if not np.isfinite(array).all():
        raise ValueError(f"Calibration field {label} holds a non-finite value.")
    return array


def _bounds_text(field: Field) -> str:
    low, high = field.minimum, field.maximum
    if low is not None and high is not None:
        return f"from {low:g} to {high:g}"
    if low is not None:
        return f"{'>' if field.above else '>='} {low:g}"
    if high is not None:
        return f"<= {high:g}"
    return ""


def _in_bounds(field: Field, number: float) -> bool:
    if field.minimum is not None and (
        number < field.minimum or (field.above and number == field.minimum)
    ):
        return False
    return field.maximum is None or number <= field.maximum


def _expected(field: Field) -> str:
    names = {
        "string": "a string",
        "integer": "an integer",
        "number": "a number",
        "boolean": "true or false",
        "strings": "a list of strings",
        "object": "an object",
    }
    expected = names.get(field.kind, "an array of numbers")
    return expected + "".join(f" or {word!r}" for word in field.words)


def _choices(values: tuple[Any, ...]) -> str:
    if len(values) == 1:
        return repr(values[0])
    return "one of " + ", ".join(repr(value) for value in values)


def _convert(field: Field, value: Any, shape: tuple[int, ...]) -> Any:
    """The value of ``field`` checked for its JSON type and range, converted."""
    name = field.name
    if field.kind == "numbers":
        array = numbers(name, value, shape)
        if field.minimum is not None or field.maximum is not None:
            outside = [entry for entry in array.ravel() if not _in_bounds(field, float(entry))]
            if outside:
                raise ValueError(
                    f"Calibration field {name!r} holds {outside[0]!r}; every entry must be "
                    f"{_bounds_text(field)}."
                )
        return array
    if field.kind == "number" and isinstance(value, str) and value in field.words:
        return float(value)
    if isinstance(value, HugeInteger):
        raise ValueError(
            f"Calibration field {name!r} holds {value!r}, beyond any value it can take."
        )
    checks: dict[str, Callable[[Any], bool]] = {
        "string": lambda item: isinstance(item, str),
        "integer": lambda item: isinstance(item, int) and not isinstance(item, bool),
        "number": _is_number,
        "boolean": lambda item: isinstance(item, bool),
        "strings": lambda item: (
            isinstance(item, list | tuple) and all(isinstance(entry, str) for entry in item)
        ),
        "object": lambda item: isinstance(item, Mapping),
    }
    if not checks[field.kind](value):
        raise ValueError(
            f"Calibration field {name!r} must be {_expected(field)}, got {shown(value)}."
        )
    if field.kind == "number":
        value = float(value)
        if not math.isfinite(value):
            words = "".join(f" or {word!r}" for word in field.words)
            raise ValueError(
                f"Calibration field {name!r} must be a finite number{words}, got {value!r}."
            )
    if field.kind in ("number", "integer") and not _in_bounds(field, value):
        words = "".join(f" or {word!r}" for word in field.words)
        raise ValueError(
            f"Calibration field {name!r} must be {_bounds_text(field)}{words}, got {value!r}."
        )
    if field.kind == "strings":
        value = tuple(value)
    if field.values and value not in field.values:
        raise ValueError(
            f"Calibration field {name!r} is {value!r}; expected {_choices(field.values)}."
        )
    if field.pattern is not None and not re.fullmatch(field.pattern, value):
        expected = field.rule.replace("`", "")
        raise ValueError(f"Calibration field {name!r} is {value!r}; expected {expected}.")
    if field.nonempty and not value:
        raise ValueError(f"Calibration field {name!r} must not be empty.")
    if field.kind == "object" and not all(isinstance(key, str) and key for key in value):
        raise ValueError(f"Calibration field {name!r} has an empty name among its keys.")
    return value


def validate(document: Mapping[str, Any], schema: DocumentSchema) -> dict[str, Any]:
    """Every field of ``document`` checked against ``schema``, converted.

    Parameters
    ----------
    document : mapping
        The parsed JSON object. Keys the schema does not list are ignored (a later magalign may
        add optional fields without changing the version).
    schema : DocumentSchema
        The type's schema.

    Returns
    -------
    dict
        Every field of the schema by name: numbers as float, arrays of numbers as float64
        arrays, arrays of strings as tuples; None for a null or an absent optional field.

    Raises
    ------
    ValueError
        For the first field that is missing, of the wrong type or shape, out of range, or
        against its rule; the message names it.
    """
    values: dict[str, Any] = {}
    for field in schema.fields:
        if field.name not in document:
            if field.required:
                raise ValueError(f"Calibration file is missing the field {field.name!r}.")
            values[field.name] = None
            continue
        value = document[field.name]
        if value is None:
            if not field.null:
                raise ValueError(
                    f"Calibration field {field.name!r} must be {_expected(field)}, got null."
                )
            values[field.name] = None
            continue
        size = len(schema.parameter_names(values))
        shape = tuple(size if length == "P" else int(length) for length in field.shape)
        converted = _convert(field, value, shape)
        if field.check is not None:
            field.check(converted, values)
        values[field.name] = converted
    if values.get("format_version") is not None:
        schema.check_version(values["format_version"], values)
    return values


# --- The rules ----------------------------------------------------------------------------


def require_sane_gain(name: str, matrix: NDArray[np.float64]) -> None:
    """Refuse a matrix that would overflow, zero or flatten the readings it is applied to."""
    largest_entry = float(np.abs(matrix).max())
    if largest_entry > MAX_GAIN:
        raise ValueError(
            f"Calibration field {name!r} holds an entry of magnitude {largest_entry:.3g}, beyond "
            f"any sensor's gain (at most {MAX_GAIN:g}): applied, it would overflow."
        )
    singular = np.linalg.svd(matrix, compute_uv=False)
    if not singular[0] >= MIN_GAIN:
        raise ValueError(
            f"Calibration field {name!r} is zero or nearly (largest singular value "
            f"{singular[0]:.3g}, below {MIN_GAIN:g}): it would write every corrected reading as 0."
        )
    condition = singular[0] / singular[-1] if singular[-1] > 0 else math.inf
    if not condition <= MAX_MATRIX_CONDITION:
        rank = int(np.sum(singular > singular[0] * 1e-12))
        kind = (
            f"of rank {rank}" if rank < 3 else f"nearly singular (condition number {condition:.3g})"
        )
        raise ValueError(
            f"Calibration field {name!r} is {kind}: it would flatten every reading onto a "
            f"{'line' if rank == 1 else 'plane'}; a calibration matrix's singular values "
            f"differ by a factor of at most {MAX_MATRIX_CONDITION:g}."
        )


def _alignment_matrix(matrix: NDArray[np.float64], values: Mapping[str, Any]) -> None:
    require_sane_gain("matrix", matrix)
    if values["model"] != "rotation":
        return
    departure = float(np.abs(matrix.T @ matrix - np.eye(3)).max())
    if departure > ROTATION_TOLERANCE:
        raise ValueError(
            "Calibration field 'matrix' of a 'rotation' model is not a rotation: its columns "
            f"are not orthonormal (matrix.T @ matrix departs from the identity by "
            f"{departure:.2g}, more than {ROTATION_TOLERANCE:g}); refit, or use model 'linear'."
        )
    if np.linalg.det(matrix) < 0:
        raise ValueError(
            "Calibration field 'matrix' of a 'rotation' model has determinant -1: it is a "
            "reflection (one axis reversed), not a rotation."
        )


def _alignment_offset(offset: NDArray[np.float64], values: Mapping[str, Any]) -> None:
    if values["model"] != "affine" and np.any(offset != 0.0):
        raise ValueError(
            f"Calibration field 'offset' is not zero, but model {values['model']!r} has no "
            "offset; only model 'affine' fits one."
        )


def _intrinsic_matrix(matrix: NDArray[np.float64], values: Mapping[str, Any]) -> None:
    model = values["model"]
    off_diagonal = matrix[~np.eye(3, dtype=bool)]
    if model == "ellipsoid" and not np.array_equal(matrix, matrix.T):
        raise ValueError("Calibration field 'matrix' of an 'ellipsoid' model must be symmetric.")
    if model == "diagonal" and np.any(off_diagonal != 0.0):
        raise ValueError("Calibration field 'matrix' of a 'diagonal' model must be diagonal.")
    if model == "sphere" and (
        np.any(off_diagonal != 0.0) or not np.all(np.diag(matrix) == matrix[0, 0])
    ):
        raise ValueError(
            "Calibration field 'matrix' of a 'sphere' model must be a multiple of the identity."
        )
    require_sane_gain("matrix", matrix)
    smallest = float(np.linalg.eigvalsh(matrix)[0])
    if not smallest > 0.0:
        raise ValueError(
            f"Calibration field 'matrix' of an intrinsic calibration must be positive definite "
            f"(positive gains); its smallest eigenvalue is {smallest:.3g}."
        )


def _parameter_names(
    schema_parameters: Mapping[str, tuple[str, ...]],
    appended: Mapping[str, tuple[str, ...]] | None = None,
) -> Check:
    def check(names: tuple[str, ...], values: Mapping[str, Any]) -> None:
        expected = schema_parameters[values["model"]]
        with_fields = ""
        for name, extra in (appended or {}).items():
            if values.get(name) is not None:
                expected = (*expected, *extra)
                with_fields += f" with {name}"
        if names != expected:
            raise ValueError(
                f"Calibration field 'parameter_names' is {list(names)}; model "
                f"{values['model']!r}{with_fields} has {list(expected)}."
            )

    return check


def _current_model(name: str, values: Mapping[str, Any]) -> None:
    if values["model"] not in INTERFERENCE_MODELS:
        raise ValueError(
            f"Calibration field 'current_name' is given, but model {values['model']!r} fits no "
            "current's interference; only models 'linear' and 'affine' do."
        )


def _with_current(value: Any, values: Mapping[str, Any]) -> None:
    """The interference and its current's peak are given only with the current's name."""
    if values["current_name"] is None:
        raise ValueError(
            "Calibration field 'current_name' is null or absent, but the interference or the "
            "current's peak is given; give the current's name or none of its fields."
        )


def _covariance(covariance: NDArray[np.float64], values: Mapping[str, Any]) -> None:
    diagonal = np.diag(covariance)
    if np.any(diagonal < 0.0):
        raise ValueError(
            "Calibration field 'covariance' has a negative variance on its diagonal "
            f"({float(diagonal.min()):.3g})."
        )
    root = np.sqrt(diagonal)
    with np.errstate(over="ignore"):  # an overflow is an asymmetry beyond any tolerance
        asymmetry = np.abs(covariance - covariance.T)
        tolerance = _SYMMETRY_TOLERANCE * np.outer(root, root) + 1e-9 * np.abs(covariance).max()
    if np.any(asymmetry > tolerance):
        raise ValueError("Calibration field 'covariance' is not symmetric.")


def _with_delay(value: float, values: Mapping[str, Any]) -> None:
    """A delay's error or rate is given only with the delay itself."""
    if values["delay_samples"] is None:
        raise ValueError(
            "Calibration field 'delay_samples' is null or absent, but the delay's error or "
            "rate is given; give the delay or none of its fields."
        )


def _at_most_samples(count: int, values: Mapping[str, Any]) -> None:
    if count > values["n_samples"]:
        raise ValueError(
            f"Calibration field 'degrees_of_freedom' is {count}, more than n_samples "
            f"({values['n_samples']})."
        )


# The attitude's conventions (magalign.attitude, a layer above: repeated, and tested equal).
ATTITUDE_CONVENTIONS = ("wxyz", "xyzw", "rpy-deg", "rpy-rad")
FRAMES = ("ENU", "NED")

REFERENCE_KINDS = ("magnetometer", "attitude", "gyroscope")
"""What an alignment's reference is: another magnetometer, an attitude with the Earth's field
(:func:`magalign.fit_to_attitude`), or a gyroscope (:func:`magalign.fit_to_gyroscope`)."""


def _with_attitude(value: Any, values: Mapping[str, Any]) -> None:
    # The checks get the value alone: name the first attitude field given.
    if value is not None and values.get("reference_kind") != "attitude":
        raise ValueError(
            "Calibration fields 'reference_field', 'reference_convention' and "
            "'reference_frame' describe an attitude's reference, but reference_kind is not "
            "'attitude'."
        )


def _with_reference_field(value: Any, values: Mapping[str, Any]) -> None:
    if (value is None) != (values.get("reference_field") is None):
        raise ValueError(
            "Calibration fields 'reference_field' and 'reference_field_source' go together."
        )


# --- The tables ---------------------------------------------------------------------------

_NAME = "not empty"
_COVARIANCE_KIND = (
    r"independent( \(rows not in time order\)| \(too few rows for batches\))?"
    r"|jackknife over [1-9][0-9]* batches"
    r"|first order, scaled by the long-run factor \S+ of [1-9][0-9]* batches"
)
_COVARIANCE_KIND_RULE = (
    '`"independent"`, `"independent (rows not in time order)"`, `"independent (too few rows '
    'for batches)"`, `"jackknife over B batches"` or `"first order, scaled by the long-run '
    'factor T of B batches"`; absent or null: `"independent"`'
)
_GAIN_RULE = (
    f"full rank: entries at most {MAX_GAIN:g} in magnitude, largest singular value at least "
    f"{MIN_GAIN:g}, singular values within a factor {MAX_MATRIX_CONDITION:g} of each other"
)


def _header(
    kind: str, direction: str, versions: tuple[FormatVersion, ...] = (FIRST_VERSION,)
) -> tuple[Field, ...]:
    later = "".join(
        f"; {version.number} where {' or '.join(f'`{name}`' for name in version.adds)} is given, "
        f"else {version.number - 1}"
        for version in versions[1:]
    )
    return (
        Field("type", "string", values=(kind,)),
        Field(
            "format_version",
            "integer",
            values=tuple(version.number for version in versions),
            rule="a newer version asks for a newer magalign" + later,
        ),
        Field("magalign_version", "string", required=False, rule="information only"),
        Field("direction", "string", values=(direction,)),
    )


def _common_tail(
    parameters: Mapping[str, tuple[str, ...]],
    appended: Mapping[str, tuple[str, ...]] | None = None,
    names_rule: str = "the model's parameter names, in order",
) -> tuple[Field, ...]:
    """The fields every fitted result has at its end: parameters, covariance, warnings."""
    return (
        Field(
            "parameter_names",
            "strings",
            rule=names_rule,
            check=_parameter_names(parameters, appended),
        ),
        Field(
            "covariance",
            "numbers",
            null=True,
            shape=("P", "P"),
            rule="P = the number of parameter_names; variances >= 0, symmetric",
            check=_covariance,
        ),
        Field(
            "covariance_kind",
            "string",
            required=False,
            null=True,
            pattern=_COVARIANCE_KIND,
            rule=_COVARIANCE_KIND_RULE,
        ),
        Field("effective_samples", "number", required=False, null=True, minimum=0.0),
        Field("warnings", "strings", required=False),
    )


_APPENDED = {"current_name": INTERFERENCE_NAMES}
# A calibration with a current's interference must not be read by a magalign that would apply
# it without the interference (an older one ignores the fields it does not know): it is
# written with format_version 2, which an older magalign refuses; one without stays version 1.
_WITH_CURRENT = (
    FIRST_VERSION,
    FormatVersion(
        2,
        adds=("current_name", "interference", "current_peak"),
        meaning="a current's interference",
    ),
)

ALIGNMENT = DocumentSchema(
    type="alignment",
    parameters=PARAMETER_NAMES,
    appended=_APPENDED,
    versions=_WITH_CURRENT,
    fields=(
        *_header("alignment", "reference = matrix @ sensor + offset", _WITH_CURRENT),
        Field("model", "string", values=tuple(PARAMETER_NAMES)),
        Field("method", "string", values=METHODS),
        Field("unit", "string", values=tuple(UNITS)),
        Field("reference_name", "string", null=True, nonempty=True, rule=_NAME),
        Field("sensor_name", "string", null=True, nonempty=True, rule=_NAME),
        Field(
            "matrix",
            "numbers",
            shape=(3, 3),
            rule=_GAIN_RULE + f"; for model `rotation` a rotation (orthonormal within "
            f"{ROTATION_TOLERANCE:g}, determinant +1)",
            check=_alignment_matrix,
        ),
        Field(
            "offset",
            "numbers",
            shape=(3,),
            minimum=-LARGEST_VALUE,
            maximum=LARGEST_VALUE,
            rule="zero unless model is `affine`",
            check=_alignment_offset,
        ),
        Field("n_samples", "integer", minimum=1),
        Field(
            "degrees_of_freedom",
            "integer",
            minimum=0,
            rule="at most n_samples",
            check=_at_most_samples,
        ),
        Field("residual_rms", "numbers", shape=(3,), minimum=0.0),
        Field("condition_number", "number", minimum=1.0),
        Field("excitation_ratio", "number", required=False, null=True, minimum=0.0, maximum=1.0),
        Field("loss", "string", required=False, null=True, values=ROBUST_LOSSES),
        Field("n_outliers", "integer", required=False, null=True, minimum=0),
        Field("noise_ratio", "number", required=False, null=True, minimum=0.0, words=("inf",)),
        Field("noise_model", "string", required=False, null=True, values=NOISE_MODELS),
        Field("field_rms", "number", required=False, null=True, minimum=0.0),
        Field("reference_noise", "number", required=False, null=True, minimum=0.0),
        Field("sensor_noise", "number", required=False, null=True, minimum=0.0),
        Field(
            "delay_samples",
            "number",
            required=False,
            null=True,
            minimum=-MAX_DELAY_SAMPLES,
            maximum=MAX_DELAY_SAMPLES,
        ),
        Field(
            "delay_stderr_samples",
            "number",
            required=False,
            null=True,
            minimum=0.0,
            rule="null where delay_samples is",
            check=_with_delay,
        ),
        Field(
            "delay_rate_hz",
            "number",
            required=False,
            null=True,
            minimum=0.0,
            above=True,
            rule="null where delay_samples is, or where the rate was not known",
            check=_with_delay,
        ),
        Field(
            "reference_kind",
            "string",
            required=False,
            null=True,
            values=REFERENCE_KINDS,
            rule="absent or null: a magnetometer",
        ),
        Field(
            "reference_field",
            "numbers",
            required=False,
            null=True,
            shape=(3,),
            minimum=-LARGEST_VALUE,
            maximum=LARGEST_VALUE,
            rule="null unless reference_kind is `attitude`",
            check=_with_attitude,
        ),
        Field(
            "reference_convention",
            "string",
            required=False,
            null=True,
            values=ATTITUDE_CONVENTIONS,
            rule="null unless reference_kind is `attitude`",
            check=_with_attitude,
        ),
        Field(
            "reference_frame",
            "string",
            required=False,
            null=True,
            values=FRAMES,
            rule="null unless reference_kind is `attitude`",
            check=_with_attitude,
        ),
        Field(
            "reference_field_source",
            "string",
            required=False,
            null=True,
            nonempty=True,
            rule="not empty; null where reference_field is",
            check=_with_reference_field,
        ),
        Field(
            "current_name",
            "string",
            required=False,
            null=True,
            nonempty=True,
            rule="not empty; model `linear` or `affine`",
            check=_current_model,
        ),
        Field(
            "interference",
            "numbers",
            required=False,
            null=True,
            shape=(3,),
            minimum=-LARGEST_VALUE,
            maximum=LARGEST_VALUE,
            rule="null where current_name is",
            check=_with_current,
        ),
        Field(
            "current_peak",
            "number",
            required=False,
            null=True,
            minimum=0.0,
            rule="null where current_name is",
            check=_with_current,
        ),
        *_common_tail(
            PARAMETER_NAMES,
            _APPENDED,
            "the model's parameter names, in order, then `k1`, `k2`, `k3` where current_name "
            "is given",
        ),
    ),
)
"""The ``"alignment"`` document (:class:`magalign.Alignment`)."""

INTRINSIC = DocumentSchema(
    type="intrinsic",
    parameters=INTRINSIC_PARAMETER_NAMES,
    appended=_APPENDED,
    versions=_WITH_CURRENT,
    fields=(
        *_header("intrinsic", "calibrated = matrix @ (raw - offset)", _WITH_CURRENT),
        Field("model", "string", values=INTRINSIC_MODELS),
        Field("unit", "string", values=tuple(UNITS)),
        Field("field", "number", null=True, minimum=SMALLEST_VALUE, maximum=LARGEST_VALUE),
        Field("sensor_name", "string", null=True, nonempty=True, rule=_NAME),
        Field(
            "matrix",
            "numbers",
            shape=(3, 3),
            rule="of the model's structure (symmetric, diagonal, a multiple of the identity), "
            "positive definite, " + _GAIN_RULE,
            check=_intrinsic_matrix,
        ),
        Field("offset", "numbers", shape=(3,), minimum=-LARGEST_VALUE, maximum=LARGEST_VALUE),
        Field("n_samples", "integer", minimum=1),
        Field(
            "degrees_of_freedom",
            "integer",
            minimum=0,
            rule="at most n_samples",
            check=_at_most_samples,
        ),
        Field("residual_rms", "number", minimum=0.0),
        Field("magnitude_spread", "number", minimum=0.0),
        Field("coverage", "number", minimum=0.0, maximum=1.0),
        Field("condition_number", "number", minimum=1.0),
        Field("converged", "boolean"),
        Field("iterations", "integer", minimum=0),
        Field("loss", "string", required=False, null=True, values=ROBUST_LOSSES),
        Field("n_outliers", "integer", required=False, null=True, minimum=0),
        Field(
            "current_name",
            "string",
            required=False,
            null=True,
            nonempty=True,
            rule="not empty",
        ),
        Field(
            "interference",
            "numbers",
            required=False,
            null=True,
            shape=(3,),
            minimum=-LARGEST_VALUE,
            maximum=LARGEST_VALUE,
            rule="null where current_name is; raw unit per unit of the current, taken off "
            "with the offset",
            check=_with_current,
        ),
        Field(
            "current_peak",
            "number",
            required=False,
            null=True,
            minimum=0.0,
            rule="null where current_name is",
            check=_with_current,
        ),
        *_common_tail(
            INTRINSIC_PARAMETER_NAMES,
            _APPENDED,
            "the model's parameter names, in order, then `k1`, `k2`, `k3` where current_name "
            "is given",
        ),
    ),
)
"""The ``"intrinsic"`` document (:class:`magalign.Intrinsic`)."""

ARRAY_CALIBRATION = DocumentSchema(
    type="array_calibration",
    parameters={},
    fields=(
        *_header(
            "array_calibration",
            "corrected = alignment.matrix @ intrinsic.matrix @ (raw - offset)",
        ),
        Field(
            "reference",
            "string",
            nonempty=True,
            rule="a name among `intrinsics`",
        ),
        Field(
            "intrinsics",
            "object",
            nonempty=True,
            rule='name → `"intrinsic"` document, checked as one; its `sensor_name` null or the '
            "name; one `unit` for all; `field` null for all or for none",
        ),
        Field(
            "alignments",
            "object",
            rule='name → `"alignment"` document, checked as one, for every sensor but the '
            "reference and no other; its `sensor_name` null or the name, its "
            "`reference_name` null or the reference",
        ),
        Field(
            "positions",
            "object",
            required=False,
            rule=f"name among `intrinsics` → 3 finite numbers, metres, at most "
            f"{LARGEST_VALUE:g} in magnitude",
        ),
    ),
)
"""The ``"array_calibration"`` document (:class:`magalign.ArrayCalibration`)."""

SCHEMAS: dict[str, DocumentSchema] = {
    schema.type: schema for schema in (ALIGNMENT, INTRINSIC, ARRAY_CALIBRATION)
}
"""Every schema, by type."""


# --- The documentation --------------------------------------------------------------------

_JSON_TYPES = {
    "string": "string",
    "integer": "integer",
    "number": "number",
    "boolean": "boolean",
    "strings": "array of strings",
    "object": "object",
}


def describe(field: Field) -> tuple[str, str, str]:
    """The JSON type, required and values cells of ``field``'s row in the documentation."""
    if field.kind == "numbers":
        dims = "×".join(str(length) for length in field.shape)
        kind = f"{dims} array of numbers" if len(field.shape) > 1 else f"{dims} numbers"
    else:
        kind = _JSON_TYPES[field.kind]
    kind += "".join(f", `{word!r}`".replace("'", '"') for word in field.words)
    if field.null:
        kind += " or null"
    required = "yes" if field.required else "no"
    parts = []
    if field.values:
        quoted = [f"`{value!r}`".replace("'", '"') for value in field.values]
        parts.append(quoted[0] if len(quoted) == 1 else "one of " + ", ".join(quoted))
    bounds = _bounds_text(field)
    if bounds:
        parts.append(("every entry " if field.kind == "numbers" else "") + bounds)
    if field.kind == "number" and "finite" not in parts:
        parts.insert(0, "finite")
    if field.kind == "numbers":
        parts.insert(0, "finite")
    if field.rule:
        parts.append(field.rule)
    return kind, required, "; ".join(parts)


def markdown_rows(schema: DocumentSchema) -> list[str]:
    """The documentation's table rows for ``schema``: field, JSON type, required, values."""
    return [
        "| " + " | ".join((f"`{field.name}`", *describe(field))) + " |" for field in schema.fields
    ]


def version_rows(schema: DocumentSchema) -> list[str]:
    """The documentation's rows of ``schema``'s versions: type, format_version, what it adds."""
    rows = []
    for version in schema.versions:
        added = ", ".join(f"`{name}`" for name in version.adds)
        rows.append(f"| `{schema.type}` | {version.number} | {added} | {version.meaning} |")
    return rows
