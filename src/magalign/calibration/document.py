"""Calibration files: JSON documents of a registered type, written atomically, read strictly.

A calibration file is a JSON object ``{"type": ..., "format_version": N, ...}``, documented in
``docs/calibration-format.md``. Every result type that can be saved subclasses
:class:`CalibrationDocument`, declares its ``TYPE`` and ``FORMAT_VERSION`` and is registered
(:func:`register`); :func:`save` writes any of them atomically and :func:`load` reads any back,
refusing unknown types and versions.

Reading is strict, so that no file can crash the reader or load into a calibration that
corrupts data: :func:`read_text` bounds the size and accepts UTF-8 with or without a BOM;
:func:`parse` refuses duplicate keys (JSON would keep the last one silently), nesting deeper
than :data:`MAX_DEPTH` (before parsing, so that no recursion limit is met) and marks integers
beyond int64 (:class:`~magalign.calibration.schema.HugeInteger`); :func:`check_header` checks
``type`` and ``format_version``; each type's ``from_dict`` checks every field against its
schema (:mod:`magalign.calibration.schema`), with one-line messages that name the field.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Collection, Mapping
from typing import Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import write_text_atomically
from magalign._version import __version__
from magalign.calibration.schema import numbers, parse_integer, shown

__all__ = [
    "MAX_BYTES",
    "MAX_DEPTH",
    "CalibrationDocument",
    "Fields",
    "ParameterEstimate",
    "check_header",
    "load",
    "parse",
    "read_document",
    "read_json",
    "read_text",
    "register",
    "save",
]

_TYPES: dict[str, type[CalibrationDocument]] = {}

DocumentT = TypeVar("DocumentT", bound="type[CalibrationDocument]")


def register(cls: DocumentT) -> DocumentT:
    """Class decorator: make a calibration type loadable by :func:`load`."""
    _TYPES[cls.TYPE] = cls
    return cls


# No calibration nests deeper than 5 (an array's covariance rows); a deeper document is refused
# before it is parsed, so that no depth of nesting can exhaust the parser's recursion.
MAX_DEPTH = 32
# An array calibration of 64 sensors takes about 1 MB; a larger file is no calibration.
MAX_BYTES = 64 * 2**20
_BOM = "\ufeff"
# A JSON string (escapes included) or a bracket: the brackets inside strings are not nesting.
_TOKENS = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"|[\[\]{}]')


class _RefusalError(ValueError):
    """A refusal raised from inside the JSON parser's hooks."""


def _object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object, refused where a key appears twice (JSON would keep the last silently)."""
    document = dict(pairs)
    if len(document) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise _RefusalError(
                    f"Calibration file has the key {key!r} twice in one object; a key must "
                    "appear once (which one was meant?)."
                )
            seen.add(key)
    return document


def _deeper_than(text: str, limit: int) -> bool:
    depth = 0
    for match in _TOKENS.finditer(text):
        token = match.group()
        if token in ("[", "{"):
            depth += 1
            if depth > limit:
                return True
        elif token in ("]", "}"):
            depth -= 1
    return False


def parse(text: str) -> Any:
    """Parse JSON text strictly: one leading BOM allowed, no duplicate keys, bounded nesting.

    Integers beyond int64 are read as :class:`~magalign.calibration.schema.HugeInteger`, so
    that the field that holds one is named when it is refused.

    Raises
    ------
    ValueError
        For text that is not JSON, nests deeper than :data:`MAX_DEPTH`, or repeats a key.
    """
    if text.startswith(_BOM):
        text = text[len(_BOM) :]
    if _deeper_than(text, MAX_DEPTH):
        raise ValueError(
            f"Calibration file nests arrays or objects more than {MAX_DEPTH} deep; "
            "no calibration does."
        )
    try:
        return json.loads(text, object_pairs_hook=_object, parse_int=parse_integer)
    except _RefusalError as refusal:
        raise ValueError(str(refusal)) from None
    except json.JSONDecodeError as error:
        raise ValueError(f"Calibration file is not valid JSON: {error}.") from None
    except RecursionError:  # not reached below MAX_DEPTH; kept as a last guard
        raise ValueError("Calibration file nests arrays or objects too deep.") from None


def read_text(path: str | os.PathLike[str]) -> str:
    """The UTF-8 text of a calibration file (a BOM kept for :func:`parse`), of bounded size.

    Raises
    ------
    ValueError
        If the file cannot be read, is larger than :data:`MAX_BYTES` or is not UTF-8.
    """
    try:
        with open(path, "rb") as stream:
            data = stream.read(MAX_BYTES + 1)
    except OSError as error:
        raise ValueError(f"Cannot read calibration file {str(path)!r}: {error.strerror}.") from None
    if len(data) > MAX_BYTES:
        raise ValueError(
            f"Calibration file {str(path)!r} is larger than {MAX_BYTES:,} bytes; no calibration is."
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"Calibration file {str(path)!r} is not UTF-8 text.") from None


def read_json(path: str | os.PathLike[str]) -> Any:
    """A JSON file read and parsed as :func:`load` does (:func:`read_text`, :func:`parse`)."""
    return parse(read_text(path))


def _listed(versions: tuple[int, ...]) -> str:
    """``1``, ``1 or 2``, ``1, 2 or 3``: the versions a type has, for messages."""
    words = [str(number) for number in versions]
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]


def check_header(
    document: Any,
    expected_type: str | None = None,
    *,
    versions: Collection[int] | None = None,
) -> dict[str, Any]:
    """Check a parsed document's ``type`` and ``format_version``; return the document.

    Parameters
    ----------
    document : object
        The parsed JSON document.
    expected_type : str, optional
        The ``type`` it must have (default: any registered type).
    versions : collection of int, optional
        The ``format_version`` values read (default: the type's ``FORMAT_VERSIONS``, from its
        schema's :attr:`~magalign.calibration.schema.DocumentSchema.versions`). A reader of
        fewer versions is how an older magalign meets a newer file.

    Raises
    ------
    ValueError
        For a document that is no object, has no ``type`` or one this magalign does not read
        (or not ``expected_type``), and for a ``format_version`` that is missing, not an
        integer, or none of the type's (a newer one asks for a newer magalign).
    """
    if not isinstance(document, dict) or "type" not in document:
        raise ValueError("Calibration file has no `type` field: it is not a magalign calibration.")
    kind = document["type"]
    if not isinstance(kind, str):
        raise ValueError(
            f"Calibration field 'type' must be a string naming the kind of calibration, got "
            f"{shown(kind)}: the file is not a magalign calibration, or was edited."
        )
    if expected_type is not None and kind != expected_type:
        raise ValueError(f"Calibration file holds a {kind!r}, not an {expected_type!r}.")
    if kind not in _TYPES:
        known = ", ".join(repr(name) for name in sorted(_TYPES))
        raise ValueError(f"Unknown calibration type {kind!r}; this magalign reads {known}.")
    supported = tuple(sorted(_TYPES[kind].FORMAT_VERSIONS if versions is None else versions))
    listed = _listed(supported)
    if "format_version" not in document:
        raise ValueError(
            "Calibration file has no `format_version` field: it is not a magalign calibration, "
            f"or was edited (magalign writes {kind!r} files with format_version {listed})."
        )
    version = document["format_version"]
    if type(version) is not int:
        raise ValueError(
            f"Calibration file has format_version {version!r}, which is not an integer: it is "
            f"not a magalign calibration, or was edited ({kind!r} files have format_version "
            f"{listed})."
        )
    if version > supported[-1]:
        plural = "s" if len(supported) > 1 else ""
        raise ValueError(
            f"Calibration file has format_version {version!r}; this magalign ({__version__}) "
            f"reads {kind!r} version{plural} {listed.replace(' or ', ' and ')}: upgrade "
            "magalign or refit."
        )
    if version not in supported:
        raise ValueError(
            f"Calibration file has format_version {version!r}, which no magalign wrote: "
            f"{kind!r} files have format_version {listed} (the file was edited, or is not a "
            "magalign calibration)."
        )
    return document


def read_document(text: str, expected_type: str | None = None) -> dict[str, Any]:
    """Parse a calibration JSON document (:func:`parse`) and check its header."""
    return check_header(parse(text), expected_type)


class Fields:
    """The fields of a JSON document other than a calibration, each read with its checks.

    Calibration documents are checked against their schema
    (:mod:`magalign.calibration.schema`); this reads the few fields of other magalign
    documents (the truth file of a simulation) with the same messages.

    Parameters
    ----------
    document : mapping
        The parsed JSON object.
    """

    def __init__(self, document: Mapping[str, Any]) -> None:
        self.document = document

    def required(self, name: str) -> Any:
        """The field as it is; refused where it is missing."""
        if name not in self.document:
            raise ValueError(f"Calibration file is missing the field {name!r}.")
        return self.document[name]

    def typed(self, name: str, kind: type) -> Any:
        """Field ``name``, which must be a string (``kind`` str) or an integer (int)."""
        value = self.required(name)
        # bool is a subclass of int in Python, but true is no count in JSON.
        if isinstance(value, bool) or not isinstance(value, kind):
            expected = "an integer" if kind is int else "a string"
            raise ValueError(f"Calibration field {name!r} must be {expected}, got {shown(value)}.")
        return value

    def array(self, name: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
        """A finite numeric array of ``shape`` (:func:`~magalign.calibration.schema.numbers`)."""
        return numbers(name, self.required(name), shape)


def _same(first: Any, second: Any) -> bool:
    if isinstance(first, np.ndarray) or isinstance(second, np.ndarray):
        if first is None or second is None:
            return first is second
        return bool(np.array_equal(first, second, equal_nan=True))
    return bool(first == second)


class CalibrationDocument:
    """What every saved result shares: its JSON text, written and read, and its equality.

    Subclasses are frozen dataclasses that define ``TYPE``, ``FORMAT_VERSION`` (the newest
    version written), ``FORMAT_VERSIONS`` (every version read: ``(FORMAT_VERSION,)`` unless
    given), ``to_dict`` and ``from_dict``; a type of several versions says which one each
    document is written with (:attr:`format_version`). Two documents are equal when every
    field is (arrays compared exactly).
    """

    TYPE: ClassVar[str]
    FORMAT_VERSION: ClassVar[int]
    FORMAT_VERSIONS: ClassVar[tuple[int, ...]]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "FORMAT_VERSION" in cls.__dict__ and "FORMAT_VERSIONS" not in cls.__dict__:
            cls.FORMAT_VERSIONS = (cls.FORMAT_VERSION,)

    @property
    def format_version(self) -> int:
        """The ``format_version`` this document is written with."""
        return self.FORMAT_VERSION

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain JSON-ready values, with ``type`` and ``format_version``."""
        raise NotImplementedError

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> Any:
        """Rebuild from :meth:`to_dict`'s output, checking every field."""
        raise NotImplementedError

    def to_json(self) -> str:
        """The calibration as a JSON document (floats written exactly, by their shortest repr)."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"

    @classmethod
    def from_json(cls, text: str) -> Any:
        """Read a calibration written by :meth:`to_json`; refuse other types and versions.

        The text is parsed as :func:`load` parses a file (:func:`parse`) and every field
        checked against the type's schema (:mod:`magalign.calibration.schema`).
        """
        return cls.from_dict(read_document(text, expected_type=cls.TYPE))

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            _same(getattr(self, name), getattr(other, name))
            for name in self.__dataclass_fields__  # type: ignore[attr-defined]
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays


class ParameterEstimate:
    """The vocabulary every fitted result shares.

    A result has ``parameter_names``, the ``parameters`` in their order, their ``covariance``
    (None where it cannot be estimated, the reason in ``warnings``), ``stderr``, the
    ``residual_rms`` of its model and the ``warnings`` its fit gave.
    """

    covariance: NDArray[np.float64] | None

    @property
    def stderr(self) -> NDArray[np.float64] | None:
        """Standard errors of the parameters: square roots of the covariance's diagonal."""
        if self.covariance is None:
            return None
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))


def save(calibration: CalibrationDocument, path: str | os.PathLike[str]) -> None:
    """Write a calibration object to ``path`` as JSON, atomically.

    Parameters
    ----------
    calibration : CalibrationDocument
        Any magalign calibration object (an alignment, an intrinsic or an array calibration).
    path : str or os.PathLike
        Destination; an existing file is replaced only once the new one is complete.
    """
    write_text_atomically(path, calibration.to_json())


def load(path: str | os.PathLike[str]) -> Any:
    """Read a calibration file written by :func:`save`; its ``type`` says which class.

    Raises
    ------
    ValueError
        If the file cannot be read, is not JSON (or repeats a key, or nests too deep), holds an
        unknown type or version, or a field that its type's schema refuses; the message names
        the file and the field.
    """
    text = read_text(path)  # its messages name the file
    try:
        document = check_header(parse(text))
        return _TYPES[document["type"]].from_dict(document)
    except ValueError as error:
        raise ValueError(f"{os.fspath(path)!r}: {error}") from None
