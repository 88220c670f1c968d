r"""Goodness of fit in words: the residual beside the field and beside the sensors' own noise.

Every calibration model assumes that the field is uniform over the array, that the model's
map is the true one, and that the sensors read at the same instants. Where those hold, the
residual of a fit is the sensors' noise; where they fail, it is larger, and the standard errors
(computed as if the model held) say nothing of the error that the failure causes. Two figures
tell the cases apart:

- the **misfit**: the residual's RMS magnitude over the field's RMS magnitude,
  :math:`\sqrt{\sum_j \mathrm{rms}(e_j)^2} / \sqrt{\overline{|r|^2}}`; above
  :data:`MISFIT_FRACTION` the fit emits :class:`~magalign.errors.MisfitWarning`;
- the **residual over the noise**: the same residual over what the two sensors' own noise would
  leave, :math:`\sqrt{3 (\sigma_r^2 + \sigma_s^2)}` with :math:`\sigma` of each sensor per axis
  from its sample-to-sample differences (:mod:`magalign.reductions.noise`). A residual many
  times the noise but small beside the field (a lab field a few percent from uniform, an
  uncorrected delay of a few milliseconds) is a figure of the summary, not an alarm.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from magalign.errors import option

__all__ = ["MISFIT_FRACTION", "misfit_message", "misfit_ratio", "noise_multiple"]

# A residual of 10 % of the field turns the field direction by up to atan(0.1) ≈ 6° and changes
# its magnitude by up to 10 %: far beyond any sensor's calibration error, so the premise of the
# model (uniform field, the right map, simultaneous readings) has failed. Measured on real
# recordings of one IMU under optical tracking (BROAD): 3-5 % for slow turns in an undisturbed
# room, 8-9 % for fast turns with a 15 ms delay left in, 12 % with a magnet near the path and
# 39 % with a magnet fixed 2 cm from the sensor.
MISFIT_FRACTION = 0.1


def _magnitude(residual_rms: NDArray[np.float64]) -> float:
    """RMS magnitude of the residual vector from its per-component RMS ``(3,)``."""
    return float(np.sqrt(np.sum(np.square(residual_rms))))


def misfit_ratio(residual_rms: NDArray[np.float64], field_rms: float) -> float:
    """The residual's RMS magnitude over the field's, dimensionless (NaN for no field)."""
    residual = _magnitude(residual_rms)
    return residual / field_rms if field_rms > 0.0 else math.nan


def noise_multiple(
    residual_rms: NDArray[np.float64], reference_noise: float | None, sensor_noise: float | None
) -> float | None:
    """The residual's RMS magnitude over the two sensors' own noise; None where unmeasured.

    ``reference_noise`` and ``sensor_noise`` are each sensor's white noise per axis (RMS over
    the axes), in the unit of ``residual_rms``.
    """
    if reference_noise is None or sensor_noise is None:
        return None
    noise = math.sqrt(3.0 * (reference_noise**2 + sensor_noise**2))
    residual = _magnitude(residual_rms)
    return residual / noise if noise > 0.0 else None


def misfit_message(
    model: str,
    residual_rms: NDArray[np.float64],
    field_rms: float,
    multiple: float | None,
    unit: str,
) -> str | None:
    """The :class:`~magalign.errors.MisfitWarning` of a fit, or None where the model fits.

    Parameters
    ----------
    model : str
        The fitted model, named in the message.
    residual_rms : numpy.ndarray
        RMS residual per component, ``(3,)``, in ``unit``.
    field_rms : float
        RMS magnitude of the reference field, in ``unit``.
    multiple : float or None
        :func:`noise_multiple`, where measured.
    unit : str
        Unit of the readings.
    """
    ratio = misfit_ratio(residual_rms, field_rms)
    if not ratio > MISFIT_FRACTION:
        return None
    residual = _magnitude(residual_rms)
    noise = "" if multiple is None else f", {multiple:.0f} times the sensors' own noise"
    affine = option("model", "'affine'", flag_value="affine")
    advice = {
        "rotation": f"{affine} (a fixed offset), or an intrinsic calibration of the sensor",
        "linear": f"{affine} (a fixed offset)",
        "affine": "an intrinsic calibration of each sensor, or a robust "
        f"{option('loss')} for spikes",
    }.get(model, "another model")
    return (
        f"The {model} model does not fit: its residual is {residual:.3g} {unit} RMS, "
        f"{100 * ratio:.0f}% of the field ({field_rms:.3g} {unit}){noise}. Usual causes: a "
        "magnet or iron that moves with the sensor, a field that is not uniform along the "
        "path, the wrong model, or a time offset between the sensors. What to try: "
        f"{advice}; fit the delay if the two sensors are not sampled together; record away "
        "from iron and magnets. The standard errors assume the model holds and understate "
        "the error."
    )
