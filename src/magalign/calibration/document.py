"""Calibration files: JSON documents of a registered type, written atomically, read strictly.

A calibration file is a JSON object ``{"type": ..., "format_version": N, ...}``, documented in
``docs/calibration-format.md``. Every result type that can be saved subclasses
:class:`CalibrationDocument`, declares its ``TYPE`` and ``FORMAT_VERSION`` and is registered
(:func:`register`); :func:`save` writes any of them atomically and :func:`load` reads any back,
refusing unknown types and versions. :class:`Fields` reads a document's fields, each checked
for its JSON type, shape and range, with a message that names the field.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import write_text_atomically
from magalign._version import __version__
from magalign.units import UNITS

__all__ = [
    "CalibrationDocument",
    "Fields",
    "ParameterEstimate",
    "load",
    "read_document",
    "register",
    "save",
]

_TYPES: dict[str, type[CalibrationDocument]] = {}

DocumentT = TypeVar("DocumentT", bound="type[CalibrationDocument]")


def register(cls: DocumentT) -> DocumentT:
    """Class decorator: make a calibration type loadable by :func:`load`."""
    _TYPES[cls.TYPE] = cls
    return cls


def read_document(text: str, expected_type: str | None = None) -> dict[str, Any]:
    """Parse a calibration JSON document and check its ``type`` and ``format_version``."""
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"Calibration file is not valid JSON: {error}.") from None
    if not isinstance(document, dict) or "type" not in document:
        raise ValueError("Calibration file has no `type` field: it is not a magalign calibration.")
    kind = document["type"]
    if expected_type is not None and kind != expected_type:
        raise ValueError(f"Calibration file holds a {kind!r}, not an {expected_type!r}.")
    if kind not in _TYPES:
        known = ", ".join(repr(name) for name in sorted(_TYPES))
        raise ValueError(f"Unknown calibration type {kind!r}; this magalign reads {known}.")
    version = document.get("format_version")
    supported = _TYPES[kind].FORMAT_VERSION
    if type(version) is not int or version != supported:
        raise ValueError(
            f"Calibration file has format_version {version!r}; this magalign ({__version__}) "
            f"reads {kind!r} version {supported}: upgrade magalign or refit."
        )
    return document


class Fields:
    """The fields of a calibration document, each read with its checks.

    Parameters
    ----------
    document : mapping
        The parsed JSON object.
    """

    def __init__(self, document: Mapping[str, Any]) -> None:
        self.document = document

    def __contains__(self, name: str) -> bool:
        return name in self.document

    def required(self, name: str) -> Any:
        """The field as it is; refused where it is missing."""
        if name not in self.document:
            raise ValueError(f"Calibration file is missing the field {name!r}.")
        return self.document[name]

    def typed(self, name: str, kind: type | tuple[type, ...], *, optional: bool = False) -> Any:
        """Field ``name``, which must be of JSON type ``kind`` (or null where ``optional``)."""
        value = self.required(name)
        if value is None and optional:
            return None
        # bool is a subclass of int in Python, but true is no count in JSON.
        if isinstance(value, bool) or not isinstance(value, kind):
            names: dict[type | tuple[type, ...], str] = {int: "an integer", str: "a string"}
            expected = names.get(kind, "a number")
            raise ValueError(f"Calibration field {name!r} must be {expected}, got {value!r}.")
        return value

    def number(self, name: str, *, optional: bool = False) -> float | None:
        """A number (integer or float) as a float, or None where ``optional`` and null."""
        value = self.typed(name, (int, float), optional=optional)
        return None if value is None else float(value)

    def optional_number(self, name: str) -> float | None:
        """A number that older files may lack altogether: None then."""
        if self.document.get(name) is None:
            return None
        return self.number(name)

    def choice(self, name: str, options: tuple[str, ...]) -> str:
        """A string among ``options``."""
        value = self.typed(name, str)
        if value not in options:
            listed = ", ".join(repr(option) for option in options)
            raise ValueError(f"Calibration field {name!r} is {value!r}; expected one of {listed}.")
        return str(value)

    def array(self, name: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
        """A finite numeric array of ``shape``."""
        value = self.required(name)
        try:
            array = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"Calibration field {name!r} is not numeric.") from None
        if array.shape != shape:
            raise ValueError(
                f"Calibration field {name!r} has shape {array.shape}, expected {shape}."
            )
        if not np.isfinite(array).all():
            raise ValueError(f"Calibration field {name!r} holds a non-finite value.")
        return array

    def covariance(self, size: int) -> NDArray[np.float64] | None:
        """The ``covariance`` field: a ``(size, size)`` array, or null."""
        if self.required("covariance") is None:
            return None
        return self.array("covariance", (size, size))

    def boolean(self, name: str) -> bool:
        """``true`` or ``false``."""
        value = self.required(name)
        if not isinstance(value, bool):
            raise ValueError(f"Calibration field {name!r} must be true or false, got {value!r}.")
        return value

    def unit(self) -> str:
        """The ``unit`` field: one of the units magalign knows (:data:`magalign.units.UNITS`)."""
        value = self.typed("unit", str)
        if value not in UNITS:
            listed = ", ".join(UNITS)
            raise ValueError(f"Calibration field 'unit' is {value!r}; expected one of {listed}.")
        return str(value)

    def strings(self, name: str) -> tuple[str, ...]:
        """A list of strings (empty where the field is absent)."""
        value = self.document.get(name, [])
        if not isinstance(value, list) or not all(isinstance(item, str) for item in value):
            raise ValueError(f"Calibration field {name!r} must be a list of strings.")
        return tuple(value)

    def loss(self, losses: tuple[str, ...]) -> tuple[str | None, int | None]:
        """The optional robust ``loss`` and ``n_outliers`` count (None in older files)."""
        loss = self.document.get("loss")
        if loss is not None:
            loss = self.choice("loss", losses)
        count = self.document.get("n_outliers")
        if count is not None:
            count = self.typed("n_outliers", int)
        return loss, count


def _same(first: Any, second: Any) -> bool:
    if isinstance(first, np.ndarray) or isinstance(second, np.ndarray):
        if first is None or second is None:
            return first is second
        return bool(np.array_equal(first, second, equal_nan=True))
    return bool(first == second)


class CalibrationDocument:
    """What every saved result shares: its JSON text, written and read, and its equality.

    Subclasses are frozen dataclasses that define ``TYPE``, ``FORMAT_VERSION``, ``to_dict``
    and ``from_dict``. Two documents are equal when every field is (arrays compared exactly).
    """

    TYPE: ClassVar[str]
    FORMAT_VERSION: ClassVar[int]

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
        """Read a calibration written by :meth:`to_json`; refuse other types and versions."""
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
        If the file cannot be read, is not JSON, or holds an unknown type or version.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as error:
        raise ValueError(f"Cannot read calibration file {str(path)!r}: {error.strerror}.") from None
    except UnicodeDecodeError:
        raise ValueError(f"Calibration file {str(path)!r} is not UTF-8 text.") from None
    try:
        document = read_document(text)
        return _TYPES[document["type"]].from_dict(document)
    except ValueError as error:
        raise ValueError(f"{os.fspath(path)!r}: {error}") from None
