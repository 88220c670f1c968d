"""A constant delay between two sensors' sampling instants, with the alignment at it.

Made by :func:`magalign.fit_delay`; the theory is in :mod:`magalign.estimators.delay`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign.calibration.alignment import Alignment
from magalign.calibration.document import ParameterEstimate

__all__ = ["DelayFit"]


@dataclass(frozen=True, eq=False)
class DelayFit(ParameterEstimate):
    """A constant delay between two sensors' sampling instants, and the alignment at it.

    The sensor's row ``i`` was taken ``delay_seconds`` after the reference's row ``i``
    (``delay_samples`` sampling intervals; negative: before). A sensor whose output lags the
    field (a filter delay) shows a negative delay. To bring the sensor onto the reference's
    instants ``t``: ``magalign.resample(t + fit.delay_seconds, sensor, t)``, then
    ``fit.alignment.apply``.

    Attributes
    ----------
    delay_samples : float
        Estimated delay, in sampling intervals.
    delay_seconds : float
        The same, seconds (``delay_samples / rate_hz``).
    stderr_samples : float
        Standard error of ``delay_samples``, in sampling intervals: from the Jacobian of the
        joint fit and the residuals' long-run covariance (module notes), to first order in the
        noise over the change of the field per sample (a warning says when that is not
        small). It includes the loss from fitting the alignment at the same time.
    alignment : Alignment
        :func:`magalign.fit_alignment` on the reference's rows and the sensor resampled at the
        estimated delay (the first and last ``ceil(max_delay_samples) + 1`` rows left out).
        Its ``covariance`` is :func:`~magalign.fit_alignment`'s, conditional on the delay and
        for independent residuals; :attr:`covariance` here has the joint one.
    iterations : int
        Gauss-Newton steps taken after the whole-sample start.
    converged : bool
        Whether the last step fell below a thousandth of the standard error, with the delay
        inside ``±max_delay_samples``. When not, a :class:`CalibrationWarning` says why.
    rate_hz : float
        Sampling rate the seconds were computed with, Hz.
    covariance : numpy.ndarray
        Joint covariance of the alignment's parameters (in the order of
        ``alignment.parameter_names``: Euler angles in rad², or matrix entries and offset)
        and the delay (last, samples²), shape ``(P + 1, P + 1)``. Unlike the alignment's own, it
        includes the delay's uncertainty and the correlation of the resampled noise. The Euler
        angles' rows and columns are NaN at gimbal lock (``beta`` at ±90°).
    noise_share : float
        The sensor noise's expected share of the energy of the sensor's change from sample to
        sample (of ``Σ |H Y'|²``, module notes). The standard error is a first-order result
        that holds while this is small: a :class:`CalibrationWarning` is emitted above 0.2.
    warnings : tuple of str
        What the delay fit found questionable (the alignment's own are in
        ``alignment.warnings``); also emitted as :class:`CalibrationWarning`.
    """

    delay_samples: float
    delay_seconds: float
    stderr_samples: float
    alignment: Alignment
    iterations: int
    converged: bool
    rate_hz: float
    covariance: NDArray[np.float64]
    noise_share: float
    warnings: tuple[str, ...] = ()

    @property
    def stderr_seconds(self) -> float:
        """Standard error of :attr:`delay_seconds`, seconds."""
        return self.stderr_samples / self.rate_hz

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the parameters in :attr:`covariance`: the alignment's, then ``"delay"``."""
        return (*self.alignment.parameter_names, "delay")

    @property
    def parameters(self) -> NDArray[np.float64]:
        """The alignment's parameters, then the delay in samples."""
        return np.append(self.alignment.parameters, self.delay_samples)

    @property
    def residual_rms(self) -> NDArray[np.float64]:
        """RMS residual per component at the fitted delay, in the alignment's unit, ``(3,)``."""
        return self.alignment.residual_rms
