"""One sensor's intrinsic calibration: ``calibrated = matrix @ (raw - offset)``.

An :class:`Intrinsic` removes a sensor's own errors (offset or hard iron, gains,
non-orthogonality, soft iron), and where it was fitted with a current the field that current
adds, ``calibrated = matrix @ (raw - offset - interference * current)``. It is made by
:func:`magalign.fit_intrinsic` and carries its residuals, covariance, excitation, coverage of
the sphere of directions and convergence.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import Any, ClassVar, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import as_vector_or_vectors
from magalign._version import __version__
from magalign.calibration._interference import (
    checked_current,
    current_fields,
    interference_values,
)
from magalign.calibration._mapping import mapped_rows
from magalign.calibration._text import summary_of
from magalign.calibration.document import CalibrationDocument, ParameterEstimate, register
from magalign.calibration.schema import INTRINSIC, validate
from magalign.models import INTERFERENCE_NAMES, INTRINSIC_PARAMETER_NAMES, intrinsic_parameters
from magalign.reductions.dask import map_rows
from magalign.reductions.partitioned import is_lazy
from magalign.units import normalise_unit, scale_between

__all__ = ["Intrinsic"]


@register
@dataclass(frozen=True, eq=False)
class Intrinsic(ParameterEstimate, CalibrationDocument):
    r"""Intrinsic calibration of one sensor: ``calibrated = matrix @ (raw - offset)``.

    For readings as ``(N, 3)`` rows, ``calibrated = (raw - offset) @ matrix.T``. The calibrated
    readings of a uniform field have the magnitude :attr:`field` (1 where it is None). The
    matrix is fixed by the readings only up to a rotation; it is the symmetric
    positive-definite one (see :mod:`magalign.estimators.intrinsic`), and the rotation that
    remains is what an alignment to another frame estimates.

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
        relative (dimensionless) where :attr:`field` is None. One number: the residual of an
        intrinsic calibration is the magnitude's.
    covariance : numpy.ndarray or None
        Covariance of the parameters, shape ``(p, p)``, in the order of
        :attr:`parameter_names`: ``o1 o2 o3`` (:attr:`unit`), then the matrix's independent
        entries, ``m11 m12 m13 m22 m23 m33`` (ellipsoid, upper triangle row by row),
        ``g1 g2 g3`` (diagonal) or ``g`` (sphere). To first order in the noise over the field:
        the Gauss-Newton normal matrix's inverse times the residual variance (residuals
        independent, zero mean, of one variance), or the jackknife over batches of readings
        where the residuals were found correlated in time (:attr:`covariance_kind`). ``None``
        only in files written when a fit with no degree of freedom was still made; such a fit
        is refused now.
    degrees_of_freedom : int
        Readings minus parameters, used to estimate the residual variance.
    condition_number : float
        Of the information against that of a recording spread evenly over the sphere (see
        :mod:`magalign.estimators.intrinsic`): 1 for such a recording, large where some
        combination of the parameters was barely seen.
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
        Unit of the raw readings (canonical spelling, :mod:`magalign.units`); the offset is in
        it.
    sensor_name : str or None
        Name of the sensor in the recording, where known.
    warnings : tuple of str
        What the fit found questionable (also emitted as :class:`CalibrationWarning`).
    loss : str or None
        The robust loss of a reweighted fit (``"huber"``, ``"tukey"``), None for a plain one.
    n_outliers : int or None
        Readings a robust fit set aside as outliers; None for a plain fit.
    covariance_kind : str
        Which noise model :attr:`covariance` rests on: ``"independent"`` (residuals independent
        from reading to reading), ``"independent (rows not in time order)"``,
        ``"independent (too few rows for batches)"``, or ``"jackknife over B batches"`` where
        the residuals were found correlated in time (:mod:`magalign.estimators.long_run`).
        ``"independent"`` in files written before it was recorded.
    effective_samples : float or None
        Independent readings the covariance is worth: :attr:`n_samples` for independent
        residuals, fewer where they are correlated; None in files written before it was
        recorded.
    interference : numpy.ndarray
        ``k``, shape ``(3,)``, in :attr:`unit` per unit of the current: the field a current
        adds to the raw reading, taken off with the offset (ArduPilot's compassmot, PX4's
        ``CAL_MAGn_XCOMP``). Zeros where no current was fitted.
    current_name : str or None
        The current (a column of the data) whose interference was fitted; None where none was,
        which is how a calibration without a current is told apart.
    current_peak : float or None
        The largest magnitude of the current in the fitted data, in its unit; None where no
        current was fitted.
    """

    TYPE: ClassVar[str] = "intrinsic"
    # 2 for a calibration with a current's interference, which an older magalign must refuse
    # rather than apply without it; 1 otherwise (:data:`magalign.calibration.schema.INTRINSIC`).
    FORMAT_VERSION: ClassVar[int] = INTRINSIC.version
    FORMAT_VERSIONS: ClassVar[tuple[int, ...]] = INTRINSIC.reads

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
    warnings: tuple[str, ...] = ()
    loss: str | None = None
    n_outliers: int | None = None
    covariance_kind: str = "independent"
    effective_samples: float | None = None
    interference: NDArray[np.float64] = dataclass_field(default_factory=lambda: np.zeros(3))
    current_name: str | None = None
    current_peak: float | None = None

    def __repr__(self) -> str:
        name = "" if self.sensor_name is None else f" {self.sensor_name!r}"
        target = "unit magnitude" if self.field is None else f"{self.field:g} {self.unit}"
        if self.current_name is not None:
            target += f", interference of {self.current_name!r}"
        return (
            f"<Intrinsic{name}: {self.model} to {target}, {self.n_samples} samples, "
            f"magnitude spread {self.magnitude_spread:.3g}, coverage {self.coverage:.0%}>"
        )

    def summary(self) -> str:
        """The summary ``magalign info`` prints (:mod:`magalign.report`)."""
        return summary_of(self)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the estimated parameters, in the order of :attr:`covariance`.

        The model's, then ``k1 k2 k3`` where a current's interference was fitted.
        """
        names = INTRINSIC_PARAMETER_NAMES[self.model]
        return names if self.current_name is None else (*names, *INTERFERENCE_NAMES)

    @property
    def parameters(self) -> NDArray[np.float64]:
        """Estimated parameter values, in the order of :attr:`parameter_names`."""
        values = intrinsic_parameters(self.model, self.offset, self.matrix)
        if self.current_name is not None:
            values = np.concatenate([values, self.interference])
        return values

    def interference_in(self, unit: str | None) -> NDArray[np.float64]:
        """:attr:`interference` in ``unit`` per unit of the current (default :attr:`unit`).

        Converted as the offset is (:meth:`in_unit`).

        Raises
        ------
        ValueError
            For an unknown unit, or between ``counts`` and a physical unit.
        """
        if unit is None:
            return self.interference
        return self.interference / scale_between(normalise_unit(unit), self.unit)

    def in_unit(self, unit: str | None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(matrix, offset)`` that calibrate raw readings in ``unit`` (default :attr:`unit`).

        With :attr:`field` given, the calibrated readings come out in ``unit`` too: only the
        offset is converted. Calibrated to unit magnitude (``field`` None), they stay of unit
        magnitude: the matrix takes the factor.

        Raises
        ------
        ValueError
            For an unknown unit, or between ``counts`` and a physical unit.
        """
        if unit is None:
            return self.matrix, self.offset
        into_calibration = scale_between(normalise_unit(unit), self.unit)
        offset = self.offset / into_calibration
        if self.field is None:
            return self.matrix * into_calibration, offset
        return self.matrix, offset

    def apply(
        self, raw: ArrayLike, *, unit: str | None = None, current: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Calibrate raw readings: ``matrix @ (raw - offset)``.

        With a current's interference fitted, ``matrix @ (raw - offset - interference *
        current)``.

        Parameters
        ----------
        raw : array_like
            Raw readings of the sensor, shape ``(N, 3)`` or ``(3,)``, in ``unit``.
        unit : str, optional
            Unit of ``raw`` (default :attr:`unit`); another physical unit converts the offset
            and the interference, ``counts`` against a physical unit (either way) is refused.
        current : array_like, optional
            The current at each reading, shape ``(N,)`` (or a number for one ``(3,)``
            reading), in the unit of the fitted current: required by a calibration with an
            interference (:attr:`current_name`), refused by one without.

        Returns
        -------
        numpy.ndarray
            The same shape: calibrated readings in ``unit`` (of magnitude :attr:`field`), or of
            unit magnitude where :attr:`field` is None. For a Dask array ``(N, 3)`` (or a Dask
            current), a Dask array of the same rows, chunks and order, computed partition by
            partition where they live (finiteness is checked then).

        Raises
        ------
        ValueError
            For readings of the wrong shape or not finite, an unknown unit, counts against
            a physical unit, a current missing or not wanted, or of the wrong shape.
        """
        matrix, offset = self.in_unit(unit)
        if is_lazy(raw) or is_lazy(current):
            if (current is None) != (self.current_name is None):
                checked_current(current, (), self.current_name, "calibration")  # refused
            # Partition by partition where they live, when computed: a lazy Dask array.
            lazy = map_rows(functools.partial(self.apply, unit=unit), raw, current, name="raw")
            return cast("NDArray[np.float64]", lazy)
        mapped = mapped_rows(  # many rows, where the compiled kernels are in use
            raw,
            "raw",
            matrix,
            current=current,
            current_name=self.current_name,
            what="calibration",
            before=offset,
            interference=None if self.current_name is None else self.interference_in(unit),
        )
        if mapped is not None:
            return mapped
        readings = as_vector_or_vectors(raw, "raw")
        values = checked_current(current, readings.shape[:-1], self.current_name, "calibration")
        if values is None:
            return (readings - offset) @ matrix.T
        interference = np.multiply.outer(values, self.interference_in(unit))
        return (readings - offset - interference) @ matrix.T

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain JSON-ready values, with ``type`` and ``format_version``."""
        return {
            "type": self.TYPE,
            "format_version": self.format_version,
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
            "loss": self.loss,
            "n_outliers": self.n_outliers,
            "parameter_names": list(self.parameter_names),
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "covariance_kind": self.covariance_kind,
            "effective_samples": self.effective_samples,
            **self._current_fields(),
            "warnings": list(self.warnings),
        }

    @property
    def format_version(self) -> int:
        """The ``format_version`` written: 2 with a current's interference, else 1."""
        return INTRINSIC.version_of(self._current_fields())

    def _current_fields(self) -> dict[str, Any]:
        return current_fields(self.current_name, self.interference, self.current_peak)

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> Intrinsic:
        """Rebuild from :meth:`to_dict`'s output, checking every field.

        Every field is checked against :data:`magalign.calibration.schema.INTRINSIC`: its JSON
        type, shape and range, and the rules between fields (the matrix has the model's
        structure and is positive definite, ``parameter_names`` are the model's ...).

        Raises
        ------
        ValueError
            For the first field that the schema refuses; the message names it.
        """
        values = validate(document, INTRINSIC)
        interference = interference_values(values)
        return cls(
            matrix=values["matrix"],
            offset=values["offset"],
            model=values["model"],
            field=values["field"],
            n_samples=values["n_samples"],
            residual_rms=values["residual_rms"],
            covariance=values["covariance"],
            degrees_of_freedom=values["degrees_of_freedom"],
            condition_number=values["condition_number"],
            magnitude_spread=values["magnitude_spread"],
            coverage=values["coverage"],
            converged=values["converged"],
            iterations=values["iterations"],
            unit=values["unit"],
            sensor_name=values["sensor_name"],
            warnings=values["warnings"] or (),
            loss=values["loss"],
            n_outliers=values["n_outliers"],
            # "independent" in files written before it was recorded.
            covariance_kind=values["covariance_kind"] or "independent",
            effective_samples=values["effective_samples"],
            **interference,
        )
