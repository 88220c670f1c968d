"""Calibration results: frozen objects that apply themselves and serialise to JSON.

An :class:`Alignment` maps one sensor's readings into a reference sensor's frame,
``reference ≈ matrix @ sensor + offset`` (the paper's Eq. 2, plus an offset for the affine
model). It is created by :func:`magalign.fit_alignment`, not by hand, and carries what the fit
knows of its own quality: residuals, parameter covariance, excitation condition.

Calibration files are JSON objects ``{"type": ..., "format_version": N, ...}``, documented in
``docs/calibration-format.md``; :func:`save` writes one atomically and :func:`load` reads any
registered type back, refusing unknown types and versions.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._atomic import write_text_atomically
from magalign._validation import as_vector_or_vectors
from magalign._version import __version__
from magalign.rotation import matrix_to_euler
from magalign.units import UNITS

__all__ = [
    "INTRINSIC_MODELS",
    "INTRINSIC_PARAMETER_NAMES",
    "METHODS",
    "PARAMETER_NAMES",
    "Alignment",
    "Intrinsic",
    "load",
    "save",
]

MATRIX_NAMES = tuple(f"h{row}{column}" for row in (1, 2, 3) for column in (1, 2, 3))
PARAMETER_NAMES: dict[str, tuple[str, ...]] = {
    "linear": MATRIX_NAMES,
    "affine": (*MATRIX_NAMES, "o1", "o2", "o3"),
    "rotation": ("alpha", "beta", "gamma"),
}
"""Order of the estimated parameters (and of ``covariance``) for each model."""

METHODS = ("lstsq", "quadratic", "tls")
"""Estimation methods: direct least squares, the paper's squared-row estimator, and total
least squares (errors in variables, :mod:`magalign.eiv`)."""

_OFFSET_NAMES = ("o1", "o2", "o3")
INTRINSIC_PARAMETER_NAMES: dict[str, tuple[str, ...]] = {
    "ellipsoid": (*_OFFSET_NAMES, "m11", "m12", "m13", "m22", "m23", "m33"),
    "diagonal": (*_OFFSET_NAMES, "g1", "g2", "g3"),
    "sphere": (*_OFFSET_NAMES, "g"),
}
"""Order of the parameters (and of ``covariance``) of each intrinsic model: the offset, then the
matrix's independent entries (upper triangle row by row; the diagonal; the one gain)."""

INTRINSIC_MODELS = tuple(INTRINSIC_PARAMETER_NAMES)
"""Intrinsic models: symmetric matrix (9 parameters), diagonal (6), multiple of identity (4)."""


_TYPES: dict[str, Any] = {}


def register(cls: Any) -> Any:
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


def _field(document: dict[str, Any], name: str) -> Any:
    if name not in document:
        raise ValueError(f"Calibration file is missing the field {name!r}.")
    return document[name]


def _typed(
    document: dict[str, Any], name: str, kind: type | tuple[type, ...], *, optional: bool = False
) -> Any:
    """Field ``name``, which must be of JSON type ``kind`` (or null where ``optional``)."""
    value = _field(document, name)
    if value is None and optional:
        return None
    # bool is a subclass of int in Python, but true is no count in JSON.
    if isinstance(value, bool) or not isinstance(value, kind):
        expected = {int: "an integer", str: "a string"}.get(kind, "a number")  # type: ignore[call-overload]
        raise ValueError(f"Calibration field {name!r} must be {expected}, got {value!r}.")
    return value


def _choice(document: dict[str, Any], name: str, options: tuple[str, ...]) -> str:
    value = _typed(document, name, str)
    if value not in options:
        listed = ", ".join(repr(option) for option in options)
        raise ValueError(f"Calibration field {name!r} is {value!r}; expected one of {listed}.")
    return value


def _array(document: dict[str, Any], name: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
    value = _field(document, name)
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"Calibration field {name!r} is not numeric.") from None
    if array.shape != shape:
        raise ValueError(f"Calibration field {name!r} has shape {array.shape}, expected {shape}.")
    if not np.isfinite(array).all():
        raise ValueError(f"Calibration field {name!r} holds a non-finite value.")
    return array


def _boolean(document: dict[str, Any], name: str) -> bool:
    value = _field(document, name)
    if not isinstance(value, bool):
        raise ValueError(f"Calibration field {name!r} must be true or false, got {value!r}.")
    return value


def _unit(document: dict[str, Any]) -> str:
    """The ``unit`` field: one of the units magalign knows (:data:`magalign.units.UNITS`)."""
    value = _typed(document, "unit", str)
    if value not in UNITS:
        listed = ", ".join(UNITS)
        raise ValueError(f"Calibration field 'unit' is {value!r}; expected one of {listed}.")
    return value


def _strings(document: dict[str, Any], name: str) -> tuple[str, ...]:
    value = document.get(name, [])
    if not isinstance(value, list) or not all(isinstance(item, str) for item in value):
        raise ValueError(f"Calibration field {name!r} must be a list of strings.")
    return tuple(value)


def _same(first: Any, second: Any) -> bool:
    if isinstance(first, np.ndarray) or isinstance(second, np.ndarray):
        if first is None or second is None:
            return first is second
        return bool(np.array_equal(first, second, equal_nan=True))
    return bool(first == second)


class CalibrationDocument:
    """What every calibration type shares: its JSON text, written and read.

    Subclasses define ``TYPE``, ``FORMAT_VERSION``, ``to_dict`` and ``from_dict``.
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


class _ArrayRecord(CalibrationDocument):
    """Equality of dataclasses that hold arrays: field by field, arrays compared exactly."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            _same(getattr(self, name), getattr(other, name))
            for name in self.__dataclass_fields__  # type: ignore[attr-defined]
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays


@register
@dataclass(frozen=True, eq=False)
class Alignment(_ArrayRecord):
    r"""Misalignment of a sensor relative to a reference sensor, and how well it is known.

    The model is ``reference ≈ matrix @ sensor + offset`` for readings as column vectors,
    i.e. ``reference ≈ sensor @ matrix.T + offset`` for ``(N, 3)`` rows (Eq. 2).

    Attributes
    ----------
    matrix : numpy.ndarray
        ``H``, shape ``(3, 3)``, dimensionless: the sensor's axes expressed in the reference
        frame. A rotation for ``model="rotation"``.
    offset : numpy.ndarray
        Shape ``(3,)``, nT. Zero unless ``model="affine"``.
    model : str
        ``"linear"`` (9 parameters), ``"affine"`` (12) or ``"rotation"`` (3).
    method : str
        ``"lstsq"`` (direct least squares), ``"quadratic"`` (the paper's Eq. 5-8) or ``"tls"``
        (total least squares: both sensors noisy).
    n_samples : int
        Samples used (those with a positive weight).
    residual_rms : numpy.ndarray
        Shape ``(3,)``, nT: RMS of ``reference - apply(sensor)`` per component (weighted RMS
        for a weighted fit).
    covariance : numpy.ndarray or None
        Covariance of the estimated parameters, in the order of :attr:`parameter_names`
        (``PARAMETER_NAMES[model]``): the matrix row by row, then the offset (nT); or the
        Euler angles ``alpha, beta, gamma`` (radians) for the rotation model. The noise model:
        residuals independent from sample to sample, zero mean, with one 3×3 covariance
        estimated from the residuals; noise on the sensor enters to first order, which holds
        while it is small against the field. ``None`` where it cannot be estimated: no degree of
        freedom left, or Euler angles at gimbal lock. For the paper's method it is the
        first-order (delta-method) covariance of :func:`magalign.paper.covariance`.
    condition_number : float
        Condition number of the excitation (see :mod:`magalign.excitation`): 1 for readings
        spread evenly over the sphere, large where some direction was barely seen.
    degrees_of_freedom : int
        Samples minus parameters per component, used to estimate the noise.
    unit : str
        Unit of the data the fit was made on (``"nT"`` for the Python API); the offset is in it.
    reference_name, sensor_name : str or None
        Names of the sensors in the recording, where known.
    warnings : tuple of str
        What the fit found questionable (also emitted as :class:`CalibrationWarning`).
    excitation_ratio : float or None
        The coverage figure of the recording for this model: RMS field along the least-seen
        direction over that along the best-seen one (:mod:`magalign.excitation`); 1 for
        readings spread evenly over the sphere, below 0.1 a warning, below 0.001 a refusal.
        None in files written before it was recorded.
    """

    TYPE: ClassVar[str] = "alignment"
    FORMAT_VERSION: ClassVar[int] = 1

    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    model: str
    method: str
    n_samples: int
    residual_rms: NDArray[np.float64]
    covariance: NDArray[np.float64] | None
    condition_number: float
    degrees_of_freedom: int
    unit: str = "nT"
    reference_name: str | None = None
    sensor_name: str | None = None
    warnings: tuple[str, ...] = field(default=())
    excitation_ratio: float | None = None

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the estimated parameters, in the order of :attr:`covariance`."""
        return PARAMETER_NAMES[self.model]

    @property
    def parameters(self) -> NDArray[np.float64]:
        """Estimated parameter values, in the order of :attr:`parameter_names`."""
        if self.model == "rotation":
            return self.euler
        if self.model == "affine":
            return np.concatenate([self.matrix.ravel(), self.offset])
        return self.matrix.ravel()

    @property
    def stderr(self) -> NDArray[np.float64] | None:
        """Standard errors of :attr:`parameters` (square roots of the covariance diagonal)."""
        if self.covariance is None:
            return None
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    @property
    def euler(self) -> NDArray[np.float64]:
        """``[alpha, beta, gamma]`` (rad, Eq. 1) of the rotation nearest to :attr:`matrix`."""
        return matrix_to_euler(self.matrix)

    @property
    def euler_stderr_degrees(self) -> NDArray[np.float64] | None:
        """Standard errors of ``alpha, beta, gamma`` in degrees (rotation model), else None."""
        if self.model != "rotation" or self.stderr is None:
            return None
        return np.rad2deg(self.stderr)

    def apply(self, sensor: ArrayLike) -> NDArray[np.float64]:
        """Carry sensor readings into the reference frame: ``matrix @ sensor + offset``.

        Parameters
        ----------
        sensor : array_like
            Readings of the sensor, shape ``(N, 3)`` or ``(3,)``, in :attr:`unit`.

        Returns
        -------
        numpy.ndarray
            The same shape, in the reference sensor's frame.
        """
        readings = as_vector_or_vectors(sensor, "sensor")
        return readings @ self.matrix.T + self.offset

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain JSON-ready values, with ``type`` and ``format_version``."""
        return {
            "type": self.TYPE,
            "format_version": self.FORMAT_VERSION,
            "magalign_version": __version__,
            "direction": "reference = matrix @ sensor + offset",
            "model": self.model,
            "method": self.method,
            "unit": self.unit,
            "reference_name": self.reference_name,
            "sensor_name": self.sensor_name,
            "matrix": self.matrix.tolist(),
            "offset": self.offset.tolist(),
            "n_samples": self.n_samples,
            "degrees_of_freedom": self.degrees_of_freedom,
            "residual_rms": self.residual_rms.tolist(),
            "condition_number": self.condition_number,
            "excitation_ratio": self.excitation_ratio,
            "parameter_names": list(self.parameter_names),
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "warnings": list(self.warnings),
        }

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> Alignment:
        """Rebuild from :meth:`to_dict`'s output, checking every field."""
        model = _choice(document, "model", tuple(PARAMETER_NAMES))
        n_parameters = len(PARAMETER_NAMES[model])
        covariance = _field(document, "covariance")
        return cls(
            matrix=_array(document, "matrix", (3, 3)),
            offset=_array(document, "offset", (3,)),
            model=model,
            method=_choice(document, "method", METHODS),
            n_samples=_typed(document, "n_samples", int),
            residual_rms=_array(document, "residual_rms", (3,)),
            covariance=None
            if covariance is None
            else _array(document, "covariance", (n_parameters, n_parameters)),
            condition_number=float(_typed(document, "condition_number", (int, float))),
            degrees_of_freedom=_typed(document, "degrees_of_freedom", int),
            unit=_unit(document),
            reference_name=_typed(document, "reference_name", str, optional=True),
            sensor_name=_typed(document, "sensor_name", str, optional=True),
            warnings=_strings(document, "warnings"),
            excitation_ratio=None
            if document.get("excitation_ratio") is None
            else float(_typed(document, "excitation_ratio", (int, float))),
        )


def _model_matrix(document: dict[str, Any], model: str) -> NDArray[np.float64]:
    """The ``matrix`` field, which must have the structure of ``model``."""
    matrix = _array(document, "matrix", (3, 3))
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
    return matrix


@register
@dataclass(frozen=True, eq=False)
class Intrinsic(_ArrayRecord):
    r"""Intrinsic calibration of one sensor: ``calibrated = matrix @ (raw - offset)``.

    For readings as ``(N, 3)`` rows, ``calibrated = (raw - offset) @ matrix.T``. The calibrated
    readings of a uniform field have the magnitude :attr:`field` (1 where it is None). The
    matrix is fixed by the readings only up to a rotation; it is the symmetric
    positive-definite one (see :mod:`magalign.intrinsic`), and the rotation that remains is
    what an alignment to another frame estimates.

    Attributes
    ----------
    matrix : numpy.ndarray
        ``M``, shape ``(3, 3)``: symmetric positive definite (``"ellipsoid"``), diagonal with
        positive gains (``"diagonal"``), or a positive multiple of the identity (``"sphere"``).
        Dimensionless where :attr:`field` is given, per :attr:`unit` where it is None.
    offset : numpy.ndarray
        Shape ``(3,)``, in :attr:`unit`: the raw reading of a zero field (hard iron included).
    model : str
        ``"ellipsoid"`` (9 parameters), ``"diagonal"`` (6) or ``"sphere"`` (4).
    field : float or None
        The field magnitude the readings were calibrated to, in :attr:`unit`; None for unit
        magnitude (counts, or a field not known).
    n_samples : int
        Readings used (those with a positive weight).
    residual_rms : float
        RMS of ``|calibrated| - field`` (weighted RMS for a weighted fit), in :attr:`unit`;
        relative (dimensionless) where :attr:`field` is None.
    covariance : numpy.ndarray or None
        Covariance of the parameters, shape ``(p, p)``, in the order of
        :attr:`parameter_names`: ``o1 o2 o3`` (:attr:`unit`), then the matrix's independent
        entries, ``m11 m12 m13 m22 m23 m33`` (ellipsoid, upper triangle row by row),
        ``g1 g2 g3`` (diagonal) or ``g`` (sphere). The Gauss-Newton normal matrix's inverse
        times the residual variance: residuals independent, zero mean, of one variance, to
        first order in the noise over the field. ``None`` where no degree of freedom is left.
    degrees_of_freedom : int
        Readings minus parameters, used to estimate the residual variance.
    condition_number : float
        Of the information against that of a recording spread evenly over the sphere (see
        :mod:`magalign.intrinsic`): 1 for such a recording, large where some combination of
        the parameters was barely seen.
    magnitude_spread : float
        Standard deviation of ``|calibrated|`` over its mean (weighted), dimensionless: what
        the calibration leaves of the magnitude's variation.
    coverage : float
        Fraction of the cells of an equal-area grid of 100 cells on the sphere of directions
        into which the calibrated readings fell: 1 for a full tumble.
    converged : bool
        Whether the maximum-likelihood refinement converged.
    iterations : int
        Passes over the data that the refinement made after its start.
    unit : str
        Unit of the raw readings (``"nT"`` unless told); the offset is in it.
    sensor_name : str or None
        Name of the sensor in the recording, where known.
    warnings : tuple of str
        What the fit found questionable (also emitted as :class:`CalibrationWarning`).
    """

    TYPE: ClassVar[str] = "intrinsic"
    FORMAT_VERSION: ClassVar[int] = 1

    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    model: str
    field: float | None
    n_samples: int
    residual_rms: float
    covariance: NDArray[np.float64] | None
    degrees_of_freedom: int
    condition_number: float
    magnitude_spread: float
    coverage: float
    converged: bool
    iterations: int
    unit: str = "nT"
    sensor_name: str | None = None
    warnings: tuple[str, ...] = field(default=())

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the estimated parameters, in the order of :attr:`covariance`."""
        return INTRINSIC_PARAMETER_NAMES[self.model]

    @property
    def parameters(self) -> NDArray[np.float64]:
        """Estimated parameter values, in the order of :attr:`parameter_names`."""
        if self.model == "sphere":
            gains = self.matrix[:1, 0]
        elif self.model == "diagonal":
            gains = np.diag(self.matrix)
        else:
            gains = self.matrix[np.triu_indices(3)]
        return np.concatenate([self.offset, gains])

    @property
    def stderr(self) -> NDArray[np.float64] | None:
        """Standard errors of :attr:`parameters` (square roots of the covariance diagonal)."""
        if self.covariance is None:
            return None
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    def apply(self, raw: ArrayLike) -> NDArray[np.float64]:
        """Calibrate raw readings: ``matrix @ (raw - offset)``.

        Parameters
        ----------
        raw : array_like
            Raw readings of the sensor, shape ``(N, 3)`` or ``(3,)``, in :attr:`unit`.

        Returns
        -------
        numpy.ndarray
            The same shape: calibrated readings, in :attr:`unit` (of magnitude :attr:`field`),
            or of unit magnitude where :attr:`field` is None.
        """
        readings = as_vector_or_vectors(raw, "raw")
        return (readings - self.offset) @ self.matrix.T

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain JSON-ready values, with ``type`` and ``format_version``."""
        return {
            "type": self.TYPE,
            "format_version": self.FORMAT_VERSION,
            "magalign_version": __version__,
            "direction": "calibrated = matrix @ (raw - offset)",
            "model": self.model,
            "unit": self.unit,
            "field": self.field,
            "sensor_name": self.sensor_name,
            "matrix": self.matrix.tolist(),
            "offset": self.offset.tolist(),
            "n_samples": self.n_samples,
            "degrees_of_freedom": self.degrees_of_freedom,
            "residual_rms": self.residual_rms,
            "magnitude_spread": self.magnitude_spread,
            "coverage": self.coverage,
            "condition_number": self.condition_number,
            "converged": self.converged,
            "iterations": self.iterations,
            "parameter_names": list(self.parameter_names),
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "warnings": list(self.warnings),
        }

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> Intrinsic:
        """Rebuild from :meth:`to_dict`'s output, checking every field."""
        model = _choice(document, "model", INTRINSIC_MODELS)
        n_parameters = len(INTRINSIC_PARAMETER_NAMES[model])
        covariance = _field(document, "covariance")
        field_value = _typed(document, "field", (int, float), optional=True)
        return cls(
            matrix=_model_matrix(document, model),
            offset=_array(document, "offset", (3,)),
            model=model,
            field=None if field_value is None else float(field_value),
            n_samples=_typed(document, "n_samples", int),
            residual_rms=float(_typed(document, "residual_rms", (int, float))),
            covariance=None
            if covariance is None
            else _array(document, "covariance", (n_parameters, n_parameters)),
            degrees_of_freedom=_typed(document, "degrees_of_freedom", int),
            condition_number=float(_typed(document, "condition_number", (int, float))),
            magnitude_spread=float(_typed(document, "magnitude_spread", (int, float))),
            coverage=float(_typed(document, "coverage", (int, float))),
            converged=_boolean(document, "converged"),
            iterations=_typed(document, "iterations", int),
            unit=_unit(document),
            sensor_name=_typed(document, "sensor_name", str, optional=True),
            warnings=_strings(document, "warnings"),
        )


def save(calibration: CalibrationDocument, path: str | os.PathLike[str]) -> None:
    """Write a calibration object to ``path`` as JSON, atomically.

    Parameters
    ----------
    calibration : Alignment or Intrinsic
        Any magalign calibration object.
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
