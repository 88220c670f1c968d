"""The alignment of one sensor to a reference: ``reference ≈ matrix @ sensor + offset``.

An :class:`Alignment` maps one sensor's readings into a reference sensor's frame (the paper's
Eq. 2, plus an offset for the affine model, plus ``interference · current`` for a fit with a
motor current). It is made by :func:`magalign.fit_alignment`, not
by hand, and carries what the fit knows of its own quality: residuals, parameter covariance,
excitation condition, warnings.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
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
from magalign.calibration.schema import ALIGNMENT, validate
from magalign.models import alignment_parameter_names
from magalign.reductions.dask import map_rows
from magalign.reductions.partitioned import is_lazy
from magalign.rotation import matrix_to_euler
from magalign.units import normalise_unit, scale_between

__all__ = ["Alignment"]


@register
@dataclass(frozen=True, eq=False)
class Alignment(ParameterEstimate, CalibrationDocument):
    r"""Misalignment of a sensor relative to a reference sensor, and how well it is known.

    The model is ``reference ≈ matrix @ sensor + offset`` for readings as column vectors,
    i.e. ``reference ≈ sensor @ matrix.T + offset`` for ``(N, 3)`` rows (Eq. 2).

    Attributes
    ----------
    matrix : numpy.ndarray
        ``H``, shape ``(3, 3)``, dimensionless: the sensor's axes expressed in the reference
        frame. A rotation for ``model="rotation"``.
    offset : numpy.ndarray
        Shape ``(3,)``, in :attr:`unit`. Zero unless ``model="affine"``.
    model : str
        ``"linear"`` (9 parameters), ``"affine"`` (12) or ``"rotation"`` (3).
    method : str
        ``"lstsq"`` (direct least squares), ``"quadratic"`` (the paper's Eq. 5-8) or ``"tls"``
        (total least squares: both sensors noisy).
    n_samples : int
        Samples used (those with a positive weight).
    residual_rms : numpy.ndarray
        Shape ``(3,)``, in :attr:`unit`: RMS of ``reference - apply(sensor)`` per component
        (weighted RMS for a weighted fit). The residual of an alignment is a 3-vector; that of
        an intrinsic calibration a magnitude, whose ``residual_rms`` is one number.
    covariance : numpy.ndarray or None
        Covariance of the estimated parameters, in the order of :attr:`parameter_names`
        (``PARAMETER_NAMES[model]``): the matrix row by row, then the offset (:attr:`unit`);
        or the Euler angles ``alpha, beta, gamma`` (radians) for the rotation model. The noise
        model: residuals independent from sample to sample, zero mean, with one 3×3 covariance
        estimated from the residuals; noise on the sensor enters to first order, which holds
        while it is small against the field. ``None`` where it cannot be given: Euler angles at
        gimbal lock (:attr:`warnings` says so); a fit with no degree of freedom left is refused.
        For the paper's method it is the first-order (delta-method) covariance of
        :func:`magalign.estimators.paper.covariance`.
    condition_number : float
        Condition number of the excitation (see :mod:`magalign.estimators.excitation`): 1 for
        readings spread evenly over the sphere, large where some direction was barely seen.
    degrees_of_freedom : int
        Samples minus parameters per component, used to estimate the noise.
    unit : str
        Unit of the data the fit was made on (canonical spelling, :mod:`magalign.units`); the
        offset and the residuals are in it.
    reference_name, sensor_name : str or None
        Names of the sensors in the recording, where known.
    warnings : tuple of str
        What the fit found questionable (also emitted as :class:`CalibrationWarning`).
    excitation_ratio : float or None
        The coverage figure of the recording for this model: RMS field along the least-seen
        direction over that along the best-seen one (:mod:`magalign.estimators.excitation`); 1
        for readings spread evenly over the sphere, below 0.1 a warning, below 0.001 a
        refusal. None in files written before it was recorded.
    loss : str or None
        The robust loss of a reweighted fit (``"huber"``, ``"tukey"``), None for plain least
        squares; the covariance is then that of the fit at the final weights.
    n_outliers : int or None
        Samples a robust fit set aside as outliers; None for a plain fit.
    noise_ratio : float or None
        The ratio ``σ_s / σ_r`` of the sensor's noise to the reference's that the fit assumed,
        dimensionless: 0 for least squares (the sensor exact), ``inf`` for an exact reference.
        None for the paper's method, and in files written before it was recorded.
    noise_model : str or None
        Where :attr:`noise_ratio` came from (:data:`magalign.models.NOISE_MODELS`):
        ``"measured"`` from the sensors' own sample-to-sample differences, ``"equal (not
        measurable)"``, ``"declared"`` by the user, ``"sensor exact"`` (declared, or least
        squares' own assumption) or ``"reference exact"``. None where :attr:`noise_ratio` is.
    covariance_kind : str
        Which noise model :attr:`covariance` rests on: ``"independent"`` (residuals independent
        from sample to sample), ``"independent (rows not in time order)"``,
        ``"independent (too few rows for batches)"``, or ``"jackknife over B batches"`` where
        the residuals were found correlated in time (:mod:`magalign.estimators.long_run`); for
        the paper's method, whose covariance is first order, ``"first order, scaled by the
        long-run factor T of B batches"``.
    effective_samples : float or None
        Independent samples the covariance is worth: :attr:`n_samples` for independent
        residuals, fewer where they are correlated; None in files written before it was
        recorded.
    field_rms : float or None
        RMS magnitude of the reference field, in :attr:`unit`: what the residual is judged
        against (:mod:`magalign.estimators.misfit`). None in files written before it was
        recorded.
    reference_noise, sensor_noise : float or None
        Each sensor's own white noise per axis (standard deviation), in :attr:`unit`, from its
        sample-to-sample differences (:mod:`magalign.reductions.noise`); None where the rows
        were not in time order or the differences did not measure it.
    delay_samples : float or None
        The sensor's constant delay behind the reference that :attr:`matrix` was fitted at
        (:func:`magalign.fit_delay`, ``magalign fit --fit-delay``), in sampling intervals: the
        sensor's row ``i`` was taken that many intervals after the reference's. None where no
        delay was fitted (and in files written before it was recorded).
    delay_stderr_samples : float or None
        Standard error of :attr:`delay_samples`, sampling intervals; None where it is.
    delay_rate_hz : float or None
        The sampling rate of the rows the delay was fitted on, Hz; None where no delay was
        fitted or the rate was not known (then :attr:`delay_seconds` is None too).
    interference : numpy.ndarray
        ``k``, shape ``(3,)``, in :attr:`unit` per unit of the current: the field a current
        adds to the reference frame, ``reference ≈ matrix @ sensor + offset + k · current``
        (ArduPilot's compassmot, PX4's ``CAL_MAGn_XCOMP``). Zeros where no current was fitted.
    current_name : str or None
        The current (a column of the data) whose interference was fitted; None where none was,
        which is how a calibration without a current is told apart.
    current_peak : float or None
        The largest magnitude of the current in the fitted data, in its unit; None where no
        current was fitted.
    reference_kind : str or None
        What the reference is (:data:`magalign.calibration.schema.REFERENCE_KINDS`):
        ``"magnetometer"``, ``"attitude"`` (the body frame of an attitude, the reference
        being the Earth's field seen through it) or ``"gyroscope"`` (the gyroscope's frame);
        None (files before it was recorded, and fits of two magnetometers) means a magnetometer.
    reference_field : numpy.ndarray or None
        For an attitude's reference, the Earth's field it was built with as east, north, up,
        ``(3,)``, in :attr:`unit`; None otherwise.
    reference_field_source : str or None
        Where :attr:`reference_field` came from: ``"given"``, ``"IGRF …"`` or ``"fitted"``.
    reference_convention, reference_frame : str or None
        For an attitude's reference, the attitude's convention (``"wxyz"``, ``"xyzw"``,
        ``"rpy-deg"``, ``"rpy-rad"``) and world frame (``"ENU"``, ``"NED"``), with which its
        columns (:attr:`reference_name`, comma-separated) give the reference again
        (``magalign report``); None otherwise.
    """

    TYPE: ClassVar[str] = "alignment"
    # 2 for a calibration with a current's interference, which an older magalign must refuse
    # rather than apply without it; 1 otherwise (:data:`magalign.calibration.schema.ALIGNMENT`).
    FORMAT_VERSION: ClassVar[int] = ALIGNMENT.version
    FORMAT_VERSIONS: ClassVar[tuple[int, ...]] = ALIGNMENT.reads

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
    warnings: tuple[str, ...] = ()
    excitation_ratio: float | None = None
    loss: str | None = None
    n_outliers: int | None = None
    noise_ratio: float | None = None
    noise_model: str | None = None
    covariance_kind: str = "independent"
    effective_samples: float | None = None
    field_rms: float | None = None
    reference_noise: float | None = None
    sensor_noise: float | None = None
    delay_samples: float | None = None
    delay_stderr_samples: float | None = None
    delay_rate_hz: float | None = None
    interference: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    current_name: str | None = None
    current_peak: float | None = None
    reference_kind: str | None = None
    reference_field: NDArray[np.float64] | None = None
    reference_field_source: str | None = None
    reference_convention: str | None = None
    reference_frame: str | None = None

    def __repr__(self) -> str:
        pair = ""
        if self.sensor_name is not None or self.reference_name is not None:
            pair = f" {self.sensor_name!r} to {self.reference_name!r}"
        angles = ", ".join(f"{value:+.4f}" for value in np.rad2deg(self.euler))
        residual = float(np.sqrt(np.sum(np.square(self.residual_rms))))
        robust = "" if self.loss is None else f", {self.loss} ({self.n_outliers} outliers)"
        if self.current_name is not None:
            robust += f", interference of {self.current_name!r}"
        return (
            f"<Alignment{pair}: {self.model} by {self.method!r}{robust}, {self.n_samples} "
            f"samples, residual {residual:.4g} {self.unit}, angles ({angles})°>"
        )

    def summary(self) -> str:
        """The summary ``magalign fit`` and ``magalign info`` print (:mod:`magalign.report`)."""
        return summary_of(self)

    @property
    def delay_seconds(self) -> float | None:
        """:attr:`delay_samples` in seconds; None without a delay or without its rate."""
        if self.delay_samples is None or self.delay_rate_hz is None:
            return None
        return self.delay_samples / self.delay_rate_hz

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the estimated parameters, in the order of :attr:`covariance`.

        The model's (``PARAMETER_NAMES[model]``), then ``k1 k2 k3`` where a current's
        interference was fitted.
        """
        return alignment_parameter_names(self.model, self.current_name is not None)

    @property
    def parameters(self) -> NDArray[np.float64]:
        """Estimated parameter values, in the order of :attr:`parameter_names`."""
        if self.model == "rotation":
            return self.euler
        values = self.matrix.ravel()
        if self.model == "affine":
            values = np.concatenate([values, self.offset])
        if self.current_name is not None:
            values = np.concatenate([values, self.interference])
        return values

    def interference_in(self, unit: str | None) -> NDArray[np.float64]:
        """:attr:`interference` in ``unit`` per unit of the current (default :attr:`unit`).

        Raises
        ------
        ValueError
            As for :meth:`offset_in`.
        """
        if unit is None:
            return self.interference
        return self.interference * scale_between(self.unit, normalise_unit(unit))

    @property
    def euler(self) -> NDArray[np.float64]:
        """``[alpha, beta, gamma]`` (rad, Eq. 1) of the rotation nearest to :attr:`matrix`."""
        return matrix_to_euler(self.matrix)

    @property
    def euler_stderr_degrees(self) -> NDArray[np.float64] | None:
        """Standard errors of ``alpha, beta, gamma`` in degrees (rotation model), else None."""
        stderr = self.stderr
        if self.model != "rotation" or stderr is None:
            return None
        return np.rad2deg(stderr)

    def offset_in(self, unit: str | None) -> NDArray[np.float64]:
        """:attr:`offset` expressed in ``unit`` (default :attr:`unit`).

        Raises
        ------
        ValueError
            For an unknown unit, or between ``counts`` and a physical unit: a calibration made
            on counts applies only to counts, and one made on a physical unit not to counts.
        """
        if unit is None:
            return self.offset
        return self.offset * scale_between(self.unit, normalise_unit(unit))

    def apply(
        self, sensor: ArrayLike, *, unit: str | None = None, current: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Carry sensor readings into the reference frame: ``matrix @ sensor + offset``.

        With a current's interference fitted, ``+ interference · current`` as well.

        Parameters
        ----------
        sensor : array_like
            Readings of the sensor, shape ``(N, 3)`` or ``(3,)``, in ``unit``.
        unit : str, optional
            Unit of ``sensor`` (default :attr:`unit`). Another physical unit converts the
            offset and the interference; ``counts`` against a physical unit (either way) is
            refused.
        current : array_like, optional
            The current at each reading, shape ``(N,)`` (or a number for one ``(3,)``
            reading), in the unit of the fitted current: required by a calibration with an
            interference (:attr:`current_name`), refused by one without.

        Returns
        -------
        numpy.ndarray
            The same shape, in the reference sensor's frame, in ``unit``. For a Dask array
            ``(N, 3)`` (or a Dask current), a Dask array of the same rows, chunks and order,
            computed partition by partition where they live (finiteness is checked then).

        Raises
        ------
        ValueError
            For readings of the wrong shape or not finite, an unknown unit, counts against
            a physical unit, a current missing or not wanted, or of the wrong shape.
        """
        offset = self.offset_in(unit)
        if is_lazy(sensor) or is_lazy(current):
            if (current is None) != (self.current_name is None):
                checked_current(current, (), self.current_name, "alignment")  # refused
            # Partition by partition where they live, when computed: a lazy Dask array.
            lazy = map_rows(functools.partial(self.apply, unit=unit), sensor, current)
            return cast("NDArray[np.float64]", lazy)
        mapped = mapped_rows(  # many rows, where the compiled kernels are in use
            sensor,
            "sensor",
            self.matrix,
            current=current,
            current_name=self.current_name,
            what="alignment",
            after=offset,
            interference=None if self.current_name is None else self.interference_in(unit),
        )
        if mapped is not None:
            return mapped
        readings = as_vector_or_vectors(sensor, "sensor")
        corrected = readings @ self.matrix.T + offset
        values = checked_current(current, readings.shape[:-1], self.current_name, "alignment")
        if values is None:
            return corrected
        return corrected + np.multiply.outer(values, self.interference_in(unit))

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain JSON-ready values, with ``type`` and ``format_version``."""
        return {
            "type": self.TYPE,
            "format_version": self.format_version,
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
            "loss": self.loss,
            "n_outliers": self.n_outliers,
            "parameter_names": list(self.parameter_names),
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "covariance_kind": self.covariance_kind,
            "effective_samples": self.effective_samples,
            "field_rms": self.field_rms,
            "reference_noise": self.reference_noise,
            "sensor_noise": self.sensor_noise,
            "delay_samples": self.delay_samples,
            "delay_stderr_samples": self.delay_stderr_samples,
            "delay_rate_hz": self.delay_rate_hz,
            "reference_kind": self.reference_kind,
            "reference_field": (
                None if self.reference_field is None else self.reference_field.tolist()
            ),
            "reference_field_source": self.reference_field_source,
            "reference_convention": self.reference_convention,
            "reference_frame": self.reference_frame,
            # JSON has no infinity: an exact reference's ratio is written as the string "inf".
            "noise_ratio": (
                "inf"
                if self.noise_ratio is not None and math.isinf(self.noise_ratio)
                else self.noise_ratio
            ),
            "noise_model": self.noise_model,
            **self._current_fields(),
            "warnings": list(self.warnings),
        }

    @property
    def format_version(self) -> int:
        """The ``format_version`` written: 2 with a current's interference, else 1."""
        return ALIGNMENT.version_of(self._current_fields())

    def _current_fields(self) -> dict[str, Any]:
        return current_fields(self.current_name, self.interference, self.current_peak)

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> Alignment:
        """Rebuild from :meth:`to_dict`'s output, checking every field.

        Every field is checked against :data:`magalign.calibration.schema.ALIGNMENT`: its JSON
        type, shape and range, and the rules between fields (the rotation model's matrix is a
        rotation, ``parameter_names`` are the model's ...).

        Raises
        ------
        ValueError
            For the first field that the schema refuses; the message names it.
        """
        values = validate(document, ALIGNMENT)
        interference = interference_values(values)
        return cls(
            matrix=values["matrix"],
            offset=values["offset"],
            model=values["model"],
            method=values["method"],
            n_samples=values["n_samples"],
            residual_rms=values["residual_rms"],
            covariance=values["covariance"],
            condition_number=values["condition_number"],
            degrees_of_freedom=values["degrees_of_freedom"],
            unit=values["unit"],
            reference_name=values["reference_name"],
            sensor_name=values["sensor_name"],
            warnings=values["warnings"] or (),
            excitation_ratio=values["excitation_ratio"],
            loss=values["loss"],
            n_outliers=values["n_outliers"],
            noise_ratio=values["noise_ratio"],
            noise_model=values["noise_model"],
            # "independent" in files written before it was recorded.
            covariance_kind=values["covariance_kind"] or "independent",
            effective_samples=values["effective_samples"],
            field_rms=values["field_rms"],
            reference_noise=values["reference_noise"],
            sensor_noise=values["sensor_noise"],
            delay_samples=values["delay_samples"],
            delay_stderr_samples=values["delay_stderr_samples"],
            delay_rate_hz=values["delay_rate_hz"],
            reference_kind=values["reference_kind"],
            reference_field=values["reference_field"],
            reference_field_source=values["reference_field_source"],
            reference_convention=values["reference_convention"],
            reference_frame=values["reference_frame"],
            **interference,
        )
