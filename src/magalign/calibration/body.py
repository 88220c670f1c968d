"""A magnetometer aligned to a body: against an attitude and the Earth's field, or a gyroscope.

Made by :func:`magalign.fit_to_attitude` and :func:`magalign.fit_to_gyroscope`. The alignment
carries the magnetometer's readings into the frame of the reference (the body whose attitude
was given, or the gyroscope's): ``body ≈ alignment.matrix @ magnetometer + offset``. It is the
document a command line fit saves, and what ``apply`` and ``export`` read; the rest of the
estimate (the Earth's field, the gyroscope's bias, the delay, with their errors) is here.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign.calibration._text import summary_of
from magalign.calibration.alignment import Alignment
from magalign.calibration.document import ParameterEstimate
from magalign.calibration.intrinsic import Intrinsic
from magalign.units import scale_between

__all__ = ["FIELD_NAMES", "GYRO_BIAS_NAMES", "OFFSET_NAMES", "REFERENCE_KINDS", "BodyAlignment"]

REFERENCE_KINDS = ("magnetometer", "attitude", "gyroscope")
"""What a magnetometer is aligned to by a :class:`BodyAlignment`
(:mod:`magalign.estimators.references`)."""

FIELD_NAMES = ("field_east", "field_north", "field_up")
"""The Earth's field's parameters where it is fitted, in the alignment's unit."""

GYRO_BIAS_NAMES = ("bias_x", "bias_y", "bias_z")
"""The gyroscope's bias where it is fitted, rad/s, in the gyroscope's frame."""

OFFSET_NAMES = ("o1", "o2", "o3")
"""The magnetometer's own offset where a gyroscope's fit estimates it, in the alignment's unit,
in the magnetometer's frame (subtracted before the rotation)."""


@dataclass(frozen=True, eq=False)
class BodyAlignment(ParameterEstimate):
    """A magnetometer aligned to a body's attitude or to a gyroscope, with what was fitted along.

    Attributes
    ----------
    alignment : Alignment
        ``reference ≈ matrix @ magnetometer + offset``, the reference frame being the body's
        (attitude) or the gyroscope's. Its own ``covariance`` is that of its parameters alone,
        the marginal of :attr:`covariance`; where a delay was fitted it holds it too
        (``delay_samples`` at ``delay_rate_hz``), for ``apply`` to shift the readings by.
    reference : str
        ``"attitude"``, ``"gyroscope"``, or ``"magnetometer"`` (another magnetometer, through
        :func:`magalign.estimators.references.fit_to_reference`).
    parameter_names : tuple of str
        The order of :attr:`parameters` and :attr:`covariance`: the alignment's parameter
        names, then :data:`OFFSET_NAMES` (the magnetometer's offset, gyroscope reference),
        :data:`FIELD_NAMES` where the field was fitted, :data:`GYRO_BIAS_NAMES` where the bias
        was, and ``"delay"`` (seconds) where the delay was.
    parameters : numpy.ndarray
        Shape ``(P,)``.
    covariance : numpy.ndarray or None
        Joint covariance, ``(P, P)``: Euler angles in rad², matrix entries, offsets and field in
        the alignment's unit, bias in (rad/s)², delay in s². None where it cannot be given
        (gimbal lock; :attr:`warnings` says so).
    covariance_kind : str
        ``"independent"`` or ``"jackknife over B batches"`` where the residuals were found
        correlated in time (:mod:`magalign.estimators.long_run`).
    effective_samples : float
        Independent samples the covariance is worth.
    n_samples : int
        Rows used.
    residual_rms : numpy.ndarray
        RMS residual per component, ``(3,)``, in :attr:`residual_unit`.
    residual_unit : str
        The alignment's unit (attitude), or that unit per second (gyroscope: the residual of
        the field's rate of change).
    field : numpy.ndarray or None
        The Earth's field as east, north, up, ``(3,)``, in the alignment's unit: given,
        from the geomagnetic model, or fitted (:attr:`field_source`). None for a gyroscope.
    field_source : str or None
        ``"given"``, ``"IGRF …"`` (the place and date) or ``"fitted"``.
    gyro_bias : numpy.ndarray or None
        The gyroscope's bias, ``(3,)``, rad/s, where fitted.
    magnetometer_offset : numpy.ndarray or None
        The magnetometer's offset (hard iron), ``(3,)``, in the alignment's unit, in its own
        frame, where a gyroscope's fit estimated it: :meth:`apply` subtracts it (after
        :attr:`intrinsic`, before the rotation). The saved calibration (:attr:`alignment`, a
        rotation) does not hold it: calibrate the magnetometer's own errors for that.
    delay_seconds : float or None
        The magnetometer's row ``i`` was taken this long after the reference's row ``i`` (the
        sign of :class:`magalign.DelayFit`: a magnetometer whose output lags is negative);
        None where no delay was fitted.
    rate_hz : float or None
        The rows' sampling rate, Hz, where it was given.
    intrinsic : Intrinsic or None
        The magnetometer's own calibration, applied before :attr:`alignment` (the model
        ``"intrinsic"``: an ellipsoid fit, then the rotation); None otherwise.
    frame : str or None
        The attitude's world frame, ``"ENU"`` or ``"NED"``; None for a gyroscope.
    convention : str or None
        The attitude's convention (``"wxyz"``, ``"xyzw"``, ``"rpy-deg"``, ``"rpy-rad"``); None
        for a gyroscope.
    iterations : int
        Gauss-Newton steps of the joint fit (0 where the fit was linear).
    converged : bool
        Whether the joint fit converged.
    warnings : tuple of str
        What the fit found questionable (also emitted as warnings); the alignment's own are in
        ``alignment.warnings``.
    """

    alignment: Alignment
    reference: str
    parameter_names: tuple[str, ...]
    parameters: NDArray[np.float64]
    covariance: NDArray[np.float64] | None
    covariance_kind: str
    effective_samples: float
    n_samples: int
    residual_rms: NDArray[np.float64]
    residual_unit: str
    field: NDArray[np.float64] | None = None
    field_source: str | None = None
    gyro_bias: NDArray[np.float64] | None = None
    magnetometer_offset: NDArray[np.float64] | None = None
    delay_seconds: float | None = None
    rate_hz: float | None = None
    intrinsic: Intrinsic | None = None
    frame: str | None = None
    convention: str | None = None
    iterations: int = 0
    converged: bool = True
    warnings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        # The alignment is the document saved: it says what its reference was, and for an
        # attitude how to build that reference again (magalign report).
        changes: dict[str, Any] = {}
        if self.alignment.reference_kind is None:
            changes["reference_kind"] = self.reference
        if self.reference == "attitude" and self.alignment.reference_field is None:
            if self.field is not None and self.field_source is not None:
                changes["reference_field"] = np.asarray(self.field, dtype=np.float64)
                changes["reference_field_source"] = self.field_source
            changes["reference_convention"] = self.convention
            changes["reference_frame"] = self.frame
        if changes:
            object.__setattr__(self, "alignment", dataclasses.replace(self.alignment, **changes))

    def __repr__(self) -> str:
        angles = ", ".join(f"{value:+.3f}" for value in np.rad2deg(self.alignment.euler))
        extra = ""
        if self.field is not None:
            extra += f", field {self.magnitude:.6g} {self.alignment.unit} ({self.field_source})"
        if self.delay_seconds is not None:
            extra += f", delay {1e3 * self.delay_seconds:+.3g} ms"
        return (
            f"<BodyAlignment to the {self.reference}: {self.alignment.model}, angles "
            f"({angles})°{extra}, {self.n_samples} samples>"
        )

    @classmethod
    def of_alignment(cls, alignment: Alignment, reference: str, **beside: Any) -> BodyAlignment:
        """An alignment fitted on its own, in this vocabulary: its parameters are the estimate.

        Parameters
        ----------
        alignment : Alignment
            A fit of the alignment alone (the reference given, not fitted along).
        reference : str
            The reference's kind (:data:`REFERENCE_KINDS`).
        **beside
            The other fields (``field``, ``field_source``, ``frame``, ``warnings`` ...).
        """
        effective = alignment.effective_samples
        return cls(
            alignment=alignment,
            reference=reference,
            parameter_names=alignment.parameter_names,
            parameters=alignment.parameters,
            covariance=alignment.covariance,
            covariance_kind=alignment.covariance_kind,
            effective_samples=float(alignment.n_samples if effective is None else effective),
            n_samples=alignment.n_samples,
            residual_rms=alignment.residual_rms,
            residual_unit=alignment.unit,
            **beside,
        )

    def summary(self) -> str:
        """The summary ``magalign fit --attitude`` and ``--gyro`` print (:mod:`magalign.report`)."""
        return summary_of(self)

    # --- Parts of the joint estimate, with their errors ---------------------------------------

    def _block(self, names: tuple[str, ...]) -> NDArray[np.float64] | None:
        if self.covariance is None or not set(names) <= set(self.parameter_names):
            return None
        index = [self.parameter_names.index(name) for name in names]
        return np.asarray(self.covariance[np.ix_(index, index)], dtype=np.float64)

    def _value(self, name: str) -> float | None:
        if name not in self.parameter_names:
            return None
        return float(self.parameters[self.parameter_names.index(name)])

    @property
    def field_covariance(self) -> NDArray[np.float64] | None:
        """Covariance of the fitted field's east, north, up, ``(3, 3)``; None unless fitted."""
        return self._block(FIELD_NAMES)

    @property
    def gyro_bias_covariance(self) -> NDArray[np.float64] | None:
        """Covariance of the fitted gyroscope bias, (rad/s)², ``(3, 3)``; None unless fitted."""
        return self._block(GYRO_BIAS_NAMES)

    @property
    def delay_stderr_seconds(self) -> float | None:
        """Standard error of :attr:`delay_seconds`; None unless a delay was fitted."""
        block = self._block(("delay",))
        return None if block is None else float(np.sqrt(max(block[0, 0], 0.0)))

    @property
    def magnitude(self) -> float:
        """``|field|``, in the alignment's unit; NaN without a field."""
        return math.nan if self.field is None else float(np.linalg.norm(self.field))

    @property
    def dip_degrees(self) -> float:
        """The field's inclination below the horizon, degrees (positive down); NaN without one."""
        if self.field is None:
            return math.nan
        east, north, up = self.field
        return float(np.degrees(np.arctan2(-up, np.hypot(east, north))))

    @property
    def declination_degrees(self) -> float:
        """The field's horizontal direction east of the world's north, degrees; NaN without one.

        For an attitude whose yaw is measured from true north, the magnetic declination; for
        an optical or other local frame, the direction of the field in it.
        """
        if self.field is None:
            return math.nan
        east, north, _ = self.field
        return float(np.degrees(np.arctan2(east, north)))

    def _field_stderr(self, gradient: NDArray[np.float64]) -> float:
        covariance = self.field_covariance
        if covariance is None:
            return math.nan
        return float(np.sqrt(max(float(gradient @ covariance @ gradient), 0.0)))

    @property
    def magnitude_stderr(self) -> float:
        """Standard error of :attr:`magnitude` (delta method); NaN unless the field was fitted."""
        if self.field is None:
            return math.nan
        return self._field_stderr(self.field / np.linalg.norm(self.field))

    @property
    def dip_stderr_degrees(self) -> float:
        """Standard error of :attr:`dip_degrees`; NaN unless the field was fitted."""
        if self.field is None:
            return math.nan
        east, north, up = self.field
        horizontal = np.hypot(east, north)
        squared = horizontal**2 + up**2
        # d/d(e, n, u) of atan2(-u, h), h = hypot(e, n).
        along = up / (horizontal * squared)
        gradient = np.array([along * east, along * north, -horizontal / squared])
        return float(np.degrees(self._field_stderr(gradient)))

    @property
    def declination_stderr_degrees(self) -> float:
        """Standard error of :attr:`declination_degrees`; NaN unless the field was fitted."""
        if self.field is None:
            return math.nan
        east, north, _ = self.field
        horizontal2 = east**2 + north**2
        gradient = np.array([north / horizontal2, -east / horizontal2, 0.0])
        return float(np.degrees(self._field_stderr(gradient)))

    # --- Correcting readings --------------------------------------------------------------------

    def apply(self, magnetometer: ArrayLike, *, unit: str | None = None) -> NDArray[np.float64]:
        """Carry magnetometer readings into the reference's frame.

        The intrinsic calibration first, if any, then the fitted offset, if any, then the
        alignment.

        Parameters
        ----------
        magnetometer : array_like
            Shape ``(N, 3)`` or ``(3,)``, in ``unit`` (default the alignment's).

        Returns
        -------
        numpy.ndarray
            Same shape, in ``unit``.
        """
        values = magnetometer
        if self.intrinsic is not None:
            values = self.intrinsic.apply(values, unit=unit)
        if self.magnetometer_offset is not None:
            offset = self.magnetometer_offset
            if unit is not None:
                offset = offset * scale_between(self.alignment.unit, unit)
            values = np.asarray(values, dtype=np.float64) - offset
        return self.alignment.apply(values, unit=unit)
