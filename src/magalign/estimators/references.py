r"""What a magnetometer is aligned to, and one entry point that fits any reference.

A reference is another magnetometer, an attitude with the Earth's field, or a gyroscope. It
gives, in its own frame, something the magnetometer's readings must match once carried into
that frame by the alignment ``H``:

- :class:`MagnetometerReference`: another magnetometer's readings, ``reference ≈ H @ sensor``
  (the paper's Eq. 2; :func:`magalign.fit_alignment`, :func:`magalign.fit_delay`);
- :class:`AttitudeReference`: a body's attitude :math:`q_t` and the Earth's field
  :math:`m_E`, whose reading in the body frame is :math:`R(q_t)^T m_E`
  (:func:`magalign.fit_to_attitude`);
- :class:`GyroscopeReference`: a gyroscope's angular rate :math:`\omega`, against which a fixed
  field changes as :math:`\dot m = -\omega \times m` (:func:`magalign.fit_to_gyroscope`).

Each has a :meth:`~Reference.fit` that returns a :class:`magalign.calibration.body.BodyAlignment`,
so that the command line, the report and the calibration file treat the three alike: the
alignment carries the magnetometer into the reference's frame, whatever the reference is.
``docs/references.md`` says when each is the right one.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign.calibration.alignment import Alignment
from magalign.calibration.body import BodyAlignment
from magalign.calibration.delay import DelayFit
from magalign.estimators.alignment import fit_alignment
from magalign.estimators.attitude_reference import fit_to_attitude
from magalign.estimators.delay import fit_delay
from magalign.estimators.gyroscope_reference import fit_to_gyroscope
from magalign.models import DEFAULT_ALIGNMENT_MODEL

__all__ = [
    "AttitudeReference",
    "GyroscopeReference",
    "MagnetometerReference",
    "Reference",
    "fit_to_reference",
]


class Reference(Protocol):
    """What every reference offers: its kind, a description, and the fit of a magnetometer."""

    kind: ClassVar[str]

    def describe(self) -> str:
        """One line: what the reference is, for summaries and reports."""
        ...

    def fit(
        self,
        magnetometer: ArrayLike,
        *,
        rate_hz: float | None = None,
        model: str | None = None,
        unit: str = "nT",
        sensor_name: str | None = None,
        **options: Any,
    ) -> BodyAlignment:
        """Align ``magnetometer`` (``(N, 3)``, one row per reference row) to this reference."""
        ...


@dataclass(frozen=True, eq=False)
class MagnetometerReference:
    """Another magnetometer's readings as the reference.

    Attributes
    ----------
    readings : array_like
        ``(N, 3)``, in the unit of the fit.
    name : str, optional
        The reference sensor's name.
    """

    readings: ArrayLike
    name: str | None = None
    kind: ClassVar[str] = "magnetometer"

    def describe(self) -> str:
        """One line: the reference magnetometer."""
        return "the magnetometer" + ("" if self.name is None else f" {self.name!r}")

    def fit(
        self,
        magnetometer: ArrayLike,
        *,
        rate_hz: float | None = None,
        model: str | None = None,
        unit: str = "nT",
        sensor_name: str | None = None,
        **options: Any,
    ) -> BodyAlignment:
        """:func:`magalign.fit_alignment`, or with ``rate_hz`` :func:`magalign.fit_delay`.

        ``model`` defaults to ``"linear"`` (the paper's); ``options`` go to the fit.
        """
        names: dict[str, Any] = {
            "unit": unit,
            "reference_name": self.name,
            "sensor_name": sensor_name,
        }
        model = model or DEFAULT_ALIGNMENT_MODEL
        if rate_hz is None:
            alignment = fit_alignment(self.readings, magnetometer, model=model, **names, **options)
            return BodyAlignment.of_alignment(alignment, "magnetometer")
        delay = fit_delay(
            self.readings, magnetometer, rate_hz=rate_hz, model=model, **names, **options
        )
        return _from_delay(delay)


@dataclass(frozen=True, eq=False)
class AttitudeReference:
    """A body's attitude and the Earth's field as the reference (:func:`magalign.fit_to_attitude`).

    Attributes
    ----------
    attitude : array_like
        ``(N, 4)`` quaternions or ``(N, 3)`` roll, pitch, yaw, body to world
        (:mod:`magalign.attitude`).
    convention : str
        ``"wxyz"``, ``"xyzw"``, ``"rpy-deg"`` or ``"rpy-rad"``.
    frame : str
        The world frame, ``"ENU"`` or ``"NED"``.
    field : None, "fit" or array_like
        The Earth's field: ``(E, N, U)`` in the unit of the fit, ``"fit"`` (fitted jointly),
        or None for the geomagnetic model at ``location`` on ``date``.
    location : (float, float, float), optional
        Latitude, longitude (degrees) and altitude (metres) for the geomagnetic model.
    date : datetime.date or str, optional
        The date for the geomagnetic model.
    field_magnitude : float, optional
        The field's magnitude where only its direction can be fitted (a linear or affine
        model with ``field="fit"``).
    name : str, optional
        A name for the attitude's source (e.g. its columns).
    """

    attitude: ArrayLike
    convention: str = "wxyz"
    frame: str = "ENU"
    field: str | ArrayLike | None = None
    location: tuple[float, float, float] | None = None
    date: dt.date | str | None = None
    field_magnitude: float | None = None
    name: str | None = None
    kind: ClassVar[str] = "attitude"

    def describe(self) -> str:
        """One line: the attitude, its convention and frame, and where the field comes from."""
        if isinstance(self.field, str):
            field = "the Earth's field fitted"
        elif self.field is None:
            field = f"the IGRF field at {self.location} on {self.date}"
        else:
            east, north, up = np.asarray(self.field, dtype=np.float64).reshape(3)
            field = f"the Earth's field ({east:.6g}, {north:.6g}, {up:.6g}) east, north, up"
        source = "" if self.name is None else f" {self.name!r}"
        return f"the attitude{source} ({self.convention}, body to {self.frame}) with {field}"

    def fit(
        self,
        magnetometer: ArrayLike,
        *,
        rate_hz: float | None = None,
        model: str | None = None,
        unit: str = "nT",
        sensor_name: str | None = None,
        **options: Any,
    ) -> BodyAlignment:
        """:func:`magalign.fit_to_attitude`; ``model`` defaults to ``"rotation"``."""
        return fit_to_attitude(
            magnetometer,
            self.attitude,
            convention=self.convention,
            frame=self.frame,
            field=self.field,
            location=self.location,
            date=self.date,
            field_magnitude=self.field_magnitude,
            rate_hz=rate_hz,
            model=model or "rotation",
            unit=unit,
            reference_name=self.name,
            sensor_name=sensor_name,
            **options,
        )


@dataclass(frozen=True, eq=False)
class GyroscopeReference:
    """A gyroscope's angular rate as the reference (:func:`magalign.fit_to_gyroscope`).

    Attributes
    ----------
    rates : array_like
        ``(N, 3)``, in the gyroscope's frame, in ``unit``.
    unit : str
        ``"rad/s"`` or ``"deg/s"``.
    fit_bias : bool
        Whether the gyroscope's bias is fitted.
    name : str, optional
        A name for the gyroscope (e.g. its columns).
    """

    rates: ArrayLike
    unit: str = "rad/s"
    fit_bias: bool = True
    name: str | None = None
    kind: ClassVar[str] = "gyroscope"

    def describe(self) -> str:
        """One line: the gyroscope, its unit and whether its bias is fitted."""
        source = "" if self.name is None else f" {self.name!r}"
        bias = "its bias fitted" if self.fit_bias else "no bias"
        return f"the gyroscope{source} ({self.unit}, {bias})"

    def fit(
        self,
        magnetometer: ArrayLike,
        *,
        rate_hz: float | None = None,
        model: str | None = None,
        unit: str = "nT",
        sensor_name: str | None = None,
        **options: Any,
    ) -> BodyAlignment:
        """:func:`magalign.fit_to_gyroscope`: a rotation; ``rate_hz`` is required.

        Raises
        ------
        ValueError
            Without ``rate_hz`` (the field's rate of change needs the sampling interval), or
            for a model other than ``"rotation"``.
        """
        if rate_hz is None:
            raise ValueError(
                "A gyroscope's reference needs the sampling rate: give rate_hz "
                "(the field's rate of change is per second)."
            )
        if model not in (None, "rotation"):
            raise ValueError(
                f"A gyroscope aligns a rotation only (the rates say nothing of scale); got "
                f"model {model!r}."
            )
        return fit_to_gyroscope(
            magnetometer,
            self.rates,
            rate_hz=rate_hz,
            gyro_unit=self.unit,
            fit_bias=self.fit_bias,
            unit=unit,
            reference_name=self.name,
            sensor_name=sensor_name,
            **options,
        )


def fit_to_reference(
    magnetometer: ArrayLike,
    reference: Reference,
    *,
    rate_hz: float | None = None,
    model: str | None = None,
    unit: str = "nT",
    sensor_name: str | None = None,
    **options: Any,
) -> BodyAlignment:
    """Align a magnetometer to any reference (module notes).

    Parameters
    ----------
    magnetometer : array_like
        ``(N, 3)``, in ``unit``, one row per row of the reference.
    reference : Reference
        A :class:`MagnetometerReference`, :class:`AttitudeReference` or
        :class:`GyroscopeReference`.
    rate_hz : float, optional
        The rows' sampling rate, Hz: with it, the delay between the two is fitted too (a
        gyroscope needs it in any case).
    model : str, optional
        The alignment's model; default the reference's (``"linear"`` for a magnetometer,
        ``"rotation"`` otherwise).
    unit : str, optional
        The magnetometer's unit.
    sensor_name : str, optional
        The magnetometer's name.
    **options
        Passed to the reference's fit.

    Returns
    -------
    BodyAlignment
        With ``reference`` the reference's kind.
    """
    return reference.fit(
        magnetometer,
        rate_hz=rate_hz,
        model=model,
        unit=unit,
        sensor_name=sensor_name,
        **options,
    )


def _from_delay(delay: DelayFit) -> BodyAlignment:
    """The same for a delay fit: the delay in seconds, last, with the joint covariance."""
    alignment = delay.alignment
    to_seconds = np.ones(delay.covariance.shape[0])
    to_seconds[-1] = 1.0 / delay.rate_hz
    covariance: NDArray[np.float64] = delay.covariance * np.multiply.outer(to_seconds, to_seconds)
    parameters = np.append(alignment.parameters, delay.delay_seconds)
    return BodyAlignment(
        alignment=_with_delay(alignment, delay),
        reference="magnetometer",
        parameter_names=(*alignment.parameter_names, "delay"),
        parameters=parameters,
        covariance=covariance,
        covariance_kind=f"{alignment.covariance_kind}; the delay's: {delay.stderr_kind}",
        effective_samples=float(
            alignment.n_samples
            if alignment.effective_samples is None
            else alignment.effective_samples
        ),
        n_samples=alignment.n_samples,
        residual_rms=alignment.residual_rms,
        residual_unit=alignment.unit,
        delay_seconds=delay.delay_seconds,
        rate_hz=delay.rate_hz,
        iterations=delay.iterations,
        converged=delay.converged,
        warnings=delay.warnings,
    )


def _with_delay(alignment: Alignment, delay: DelayFit) -> Alignment:
    """The alignment holding its delay, for ``apply`` to shift the sensor by."""
    return dataclasses.replace(
        alignment,
        delay_samples=delay.delay_samples,
        delay_stderr_samples=delay.stderr_samples,
        delay_rate_hz=delay.rate_hz,
    )
