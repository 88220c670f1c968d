"""A constant delay between two sensors' sampling instants, with the alignment at it.

Made by :func:`magalign.fit_delay`; the theory is in :mod:`magalign.estimators.delay`.
"""

from __future__ import annotations

import math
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
        Standard error of ``delay_samples``, in sampling intervals, of the kind
        :attr:`stderr_kind` says: the sandwich (from the Jacobian of the joint fit and the
        residuals' long-run covariance over a few lags, to first order in the noise over the
        change of the field per sample; it includes the loss from fitting the alignment at the
        same time), or the jackknife over contiguous segments of the rows where those disagree
        by more than the sandwich allows (module notes).
    alignment : Alignment
        :func:`magalign.fit_alignment` on the reference's rows and the sensor resampled at the
        estimated delay (the first and last ``ceil(max_delay_samples) + 1`` rows left out).
        Its ``covariance`` is :func:`~magalign.fit_alignment`'s, conditional on the delay (the
        jackknife over batches of rows where the residuals are correlated in time);
        :attr:`covariance` here has the joint one.
    iterations : int
        Newton steps taken after the search on the fine grid (0 for an upsampled stream, whose
        delay is the vertex of the grid's averaged profile).
    converged : bool
        Whether the least residual was found inside the fine grid and, for a stream that is
        not upsampled, the last Newton step fell below a thousandth of the standard error,
        with the delay inside ``±max_delay_samples``. When not, a :class:`CalibrationWarning`
        says why.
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
    stderr_kind : str
        Which error :attr:`stderr_samples` is: ``"sandwich"``, or ``"jackknife over K
        segments"`` (delete-one-segment jackknife over ``K`` contiguous segments).
    sandwich_stderr_samples : float
        The sandwich standard error of the delay, samples, whichever is reported.
    jackknife_stderr_samples : float
        The jackknife standard error over :attr:`segments` segments, samples; NaN where the
        recording was too short to split (fewer than 8 segments of 200 rows).
    segments : int
        Contiguous segments of the jackknife (0: none).
    repeated_fraction : float
        Fraction of the sensor's rows equal to the row before them, in ``[0, 1]``.
    interpolated_fraction : float
        Fraction of the sensor's rows (not repeated) that are the midpoint of their neighbours
        to rounding, in ``[0, 1]``.
    native_rate_hz : float or None
        The sensor's apparent native sampling rate, Hz: ``rate_hz`` times the fraction of rows
        that are new. None for a fit made before it was recorded.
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
    stderr_kind: str = "sandwich"
    sandwich_stderr_samples: float = math.nan
    jackknife_stderr_samples: float = math.nan
    segments: int = 0
    repeated_fraction: float = 0.0
    interpolated_fraction: float = 0.0
    native_rate_hz: float | None = None

    def __repr__(self) -> str:
        return (
            f"<DelayFit: {self.delay_samples:+.4g} ± {self.stderr_samples:.2g} samples "
            f"({self.delay_seconds:+.4g} s at {self.rate_hz:g} Hz), {self.alignment.model} "
            f"alignment, {'converged' if self.converged else 'not converged'}>"
        )

    @property
    def upsampled(self) -> bool:
        """Whether under 90% of the sensor's rows are new: its stream repeats or interpolates."""
        return self.repeated_fraction + self.interpolated_fraction > 0.1

    def summary(self) -> str:
        """One line: the delay with its error and the kind of error, and the sensor's stream."""
        stream = (
            f"stream: {self.repeated_fraction:.0%} repeated, "
            f"{self.interpolated_fraction:.0%} interpolated rows"
        )
        if self.native_rate_hz is not None:
            stream += f", native rate about {self.native_rate_hz:.4g} Hz"
        return (
            f"delay of the sensor: {self.delay_samples:+.4g} ± {self.stderr_samples:.2g} samples "
            f"({1e3 * self.delay_seconds:+.4g} ± {1e3 * self.stderr_seconds:.2g} ms at "
            f"{self.rate_hz:.6g} Hz; {self.stderr_kind}); {stream}"
        )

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
