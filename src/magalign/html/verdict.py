"""The verdict on one sensor's calibration and on the array: pass, caveats or fail, with reasons.

Every reason is read from the calibration's own fields (its warnings, excitation ratio, field
and noise figures, outliers, delay) and from the data's coverage of directions; each says what
is wrong in words and what to do about it. The thresholds are named here with where they come
from, so that the page and its tests share them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from magalign.autopilots.ardupilot import (
    CALIBRATOR_DIAGONAL,
    CALIBRATOR_OFFDIAGONAL,
    OFFSETS_MAX_DEFAULT,
)
from magalign.errors import option
from magalign.estimators.excitation import WEAK_EXCITATION_RATIO
from magalign.estimators.misfit import MISFIT_FRACTION, noise_multiple
from magalign.html.sphere import Coverage
from magalign.units import scale_between

__all__ = [
    "CAVEAT",
    "COVERAGE_CAVEAT_GAPS",
    "COVERAGE_FAIL_GAPS",
    "DEFAULT_REMEDIES",
    "FAIL",
    "LEVELS",
    "MISFIT_CAVEAT_FRACTION",
    "NOISE_CAVEAT_MULTIPLE",
    "OUTLIER_CAVEAT_FRACTION",
    "PASS",
    "Reason",
    "Verdict",
    "judge",
    "remedies_for",
    "worst",
]

PASS, CAVEAT, FAIL = "pass", "usable with caveats", "fail"
LEVELS = (PASS, CAVEAT, FAIL)
"""The three verdicts, best first."""

COVERAGE_CAVEAT_GAPS = 30
"""More unseen cells than this (of 100) is a caveat: a fit of an ellipsoid is still determined,
but its offset and scales lean on a few regions of the sphere."""

COVERAGE_FAIL_GAPS = 60
"""More unseen cells than this fails: a turn about one axis alone (a planar turn, a band of about
a fifth of the cells) cannot determine the response along that axis."""

MISFIT_CAVEAT_FRACTION = 0.02
"""A residual above 2% of the field is a caveat (a heading error of about a degree); above
:data:`magalign.estimators.misfit.MISFIT_FRACTION` (10%) the fit fails, as ``fit`` warns."""

NOISE_CAVEAT_MULTIPLE = 10.0
"""A residual this many times the sensors' noise is a caveat: the model misses something
(the same rule as :data:`magalign.report.ADVICE_NOISE_MULTIPLE`)."""

OUTLIER_CAVEAT_FRACTION = 0.05
"""A robust fit that set aside more than 5% of the rows is a caveat: interference, not spikes."""


DEFAULT_REMEDIES = ("try a robust loss", "the affine model", "a delay fit")
"""What to try against a residual far above the noise, where the fit's options are not known."""


def remedies_for(model: str, loss: str | None, delay_fitted: bool) -> tuple[str, ...]:
    """The remedies of :data:`DEFAULT_REMEDIES` that a fit of ``model`` and ``loss`` has not used.

    As :func:`magalign.report.advice_lines`: a robust loss against spikes and interference, the
    affine model against a constant offset between the sensors, a delay fit against a lag.
    """
    chosen = []
    if loss is None:
        chosen.append(f"try a robust loss ({option('loss', repr('tukey'), flag_value='tukey')})")
    if model != "affine":
        chosen.append(f"the affine model ({option('model', repr('affine'), flag_value='affine')})")
    if not delay_fitted:
        chosen.append(f"a delay fit ({option('fit_delay')})")
    return tuple(chosen)


@dataclass(frozen=True)
class Reason:
    """One reason for a verdict: its level, its topic, what is wrong and what to do."""

    level: str
    topic: str
    text: str
    action: str = ""


@dataclass(frozen=True)
class Verdict:
    """A verdict (:data:`LEVELS`) and the reasons behind it, worst first."""

    level: str
    reasons: tuple[Reason, ...]


def worst(levels: list[str]) -> str:
    """The worst of ``levels`` (:data:`PASS` for none)."""
    return max(levels, key=LEVELS.index, default=PASS)


def _ardupilot_bounds(
    matrix: NDArray[np.float64], offset: NDArray[np.float64], unit: str
) -> list[Reason]:
    """Where ArduPilot's calibrator would refuse this map.

    From ``CompassCalibrator::fit_acceptable`` (``libraries/AP_Compass/CompassCalibrator.cpp``)
    and ``COMPASS_OFFS_MAX`` (``AP_Compass.cpp``), through :mod:`magalign.autopilots.ardupilot`.
    """
    reasons = []
    if unit != "counts":
        offsets_mg = np.abs(offset) * scale_between(unit, "mG")
        if np.any(offsets_mg > OFFSETS_MAX_DEFAULT):
            reasons.append(
                Reason(
                    CAVEAT,
                    "bounds",
                    f"offset of {offsets_mg.max():.0f} mG exceeds ArduPilot's COMPASS_OFFS_MAX "
                    f"({OFFSETS_MAX_DEFAULT:.0f} mG): an export would be refused.",
                    "Move the compass away from magnetised parts, or raise COMPASS_OFFS_MAX.",
                )
            )
    diagonal = np.diag(matrix)
    low, high = CALIBRATOR_DIAGONAL
    off = matrix[~np.eye(3, dtype=bool)]
    scale = float(np.mean(np.abs(diagonal))) or 1.0
    # The firmware's bounds are on the map normalised to a mean scale of 1 (its COMPASS_SCALE).
    if np.any(np.abs(diagonal) / scale <= low) or np.any(np.abs(diagonal) / scale >= high):
        reasons.append(
            Reason(
                CAVEAT,
                "bounds",
                f"a diagonal term outside ArduPilot's ({low}, {high}): its calibrator would "
                "refuse this map.",
                "Check the sensor's axes and units; recalibrate with more turning.",
            )
        )
    if np.any(np.abs(off) / scale > CALIBRATOR_OFFDIAGONAL):
        reasons.append(
            Reason(
                CAVEAT,
                "bounds",
                f"an off-diagonal term above ArduPilot's {CALIBRATOR_OFFDIAGONAL}: its calibrator "
                "would refuse this map.",
                "Check the sensor's axes; an axis swapped or inverted shows this way.",
            )
        )
    return reasons


def judge(
    *,
    coverage: Coverage | None,
    residual_rms: NDArray[np.float64],
    field_rms: float | None,
    unit: str,
    warnings: tuple[str, ...] = (),
    excitation_ratio: float | None = None,
    reference_noise: float | None = None,
    sensor_noise: float | None = None,
    n_samples: int = 0,
    n_outliers: int | None = None,
    delay_samples: float | None = None,
    delay_stderr_samples: float | None = None,
    matrix: NDArray[np.float64] | None = None,
    offset: NDArray[np.float64] | None = None,
    remedies: tuple[str, ...] = DEFAULT_REMEDIES,
) -> Verdict:
    """The verdict on one sensor's calibration.

    Parameters
    ----------
    coverage : Coverage or None
        The calibrated field directions' coverage (:func:`magalign.html.sphere.coverage`).
    residual_rms : numpy.ndarray
        Per-component RMS of the residual, shape ``(3,)``, in ``unit``, over the full data.
    field_rms : float or None
        RMS magnitude of the field, in ``unit``.
    unit : str
        The unit of ``residual_rms``, ``field_rms``, the noise figures and ``offset``.
    warnings, excitation_ratio, reference_noise, sensor_noise, n_samples, n_outliers, \
delay_samples, delay_stderr_samples
        The calibration's own fields (:class:`magalign.Alignment`).
    matrix, offset : numpy.ndarray, optional
        A raw-to-calibrated map ``(3, 3)`` and its offset ``(3,)``: checked against the bounds of
        ArduPilot's calibrator.
    remedies : tuple of str, optional
        What to try where the residual is too large, in words: only the options the fit did not
        already use (default :data:`DEFAULT_REMEDIES`).

    Returns
    -------
    Verdict
    """
    reasons: list[Reason] = []
    if coverage is not None:
        level = (
            FAIL
            if coverage.gaps > COVERAGE_FAIL_GAPS
            else CAVEAT
            if coverage.gaps > COVERAGE_CAVEAT_GAPS
            else PASS
        )
        motion = "; ".join(coverage.motions)
        text = f"{coverage.gaps} of 100 regions of directions never seen."
        if coverage.motions:
            text += f" The field never came near the sensor's {', '.join(coverage.missing_axes)}."
        reasons.append(
            Reason(
                level, "coverage", text, (motion[0].upper() + motion[1:] + ".") if motion else ""
            )
        )
    if excitation_ratio is not None and excitation_ratio < WEAK_EXCITATION_RATIO:
        reasons.append(
            Reason(
                CAVEAT,
                "excitation",
                f"excitation ratio {excitation_ratio:.2g} (below {WEAK_EXCITATION_RATIO}): the "
                "turning leaves some direction barely determined.",
                "Turn the array about all three axes.",
            )
        )
    if field_rms is not None and field_rms > 0.0:
        share = float(np.linalg.norm(residual_rms)) / field_rms
        multiple = noise_multiple(residual_rms, reference_noise, sensor_noise)
        words = f"residual {100 * share:.2g}% of the field"
        if multiple is not None:
            words += f", {multiple:.3g}× the sensors' own noise"
        level = (
            FAIL if share > MISFIT_FRACTION else CAVEAT if share > MISFIT_CAVEAT_FRACTION else PASS
        )
        if level == PASS and multiple is not None and multiple > NOISE_CAVEAT_MULTIPLE:
            level = CAVEAT
        tries = "; ".join((*remedies, "check for interference (motors, a current)"))
        action = f"The model misses something: {tries}." if level != PASS else ""
        reasons.append(Reason(level, "misfit", words + ".", action))
    if (
        n_outliers is not None
        and n_samples > 0
        and n_outliers / n_samples > OUTLIER_CAVEAT_FRACTION
    ):
        reasons.append(
            Reason(
                CAVEAT,
                "outliers",
                f"{n_outliers} of {n_samples} rows ({100 * n_outliers / n_samples:.2g}%) set aside "
                "by the robust loss.",
                "Look for interference in those stretches (motors, a current, a magnet nearby).",
            )
        )
    if delay_samples is not None:
        error = "" if delay_stderr_samples is None else f" ± {delay_stderr_samples:.2g}"
        reasons.append(
            Reason(
                PASS,
                "time offset",
                f"a delay of {delay_samples:.3g}{error} samples between the sensors was fitted; "
                "the plots here show the rows as recorded, not shifted by it.",
            )
        )
    if matrix is not None and offset is not None:
        reasons.extend(_ardupilot_bounds(matrix, offset, unit))
    for warning in warnings:
        reasons.append(Reason(CAVEAT, "warning", warning))
    reasons.sort(key=lambda reason: -LEVELS.index(reason.level))
    return Verdict(worst([reason.level for reason in reasons]), tuple(reasons))


def finite(value: float | None) -> bool:
    """Whether ``value`` is a finite number."""
    return value is not None and math.isfinite(value)
