"""Plain-text summaries of calibrations, separate from the fits (as lmfit's fit reports)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from magalign.calibration import Alignment

__all__ = ["alignment_summary"]

_DIRECTIONS = {
    "linear": "reference = H @ sensor",
    "affine": "reference = H @ sensor + offset",
    "rotation": "reference = R @ sensor",
}


def _matrix_lines(matrix: NDArray[np.float64], stderr: NDArray[np.float64] | None) -> list[str]:
    lines = []
    for row in range(3):
        cells = []
        for column in range(3):
            value = f"{matrix[row, column]:+.9f}"
            if stderr is not None:
                value += f" ± {stderr[3 * row + column]:.1e}"
            cells.append(value)
        lines.append("    [" + ",  ".join(cells) + "]")
    return lines


def alignment_summary(
    alignment: Alignment,
    *,
    rows_read: int | None = None,
    rows_skipped: int | None = None,
    residual_rms_before: NDArray[np.float64] | None = None,
) -> str:
    """Human summary of an alignment: matrix, angles, residuals, condition and warnings.

    Parameters
    ----------
    alignment : Alignment
        The calibration.
    rows_read, rows_skipped : int, optional
        Row counts of the file it was fitted on.
    residual_rms_before : numpy.ndarray, optional
        RMS of ``reference - sensor`` per component before correction, in the data's unit.

    Returns
    -------
    str
        Several lines, no trailing newline.
    """
    unit = alignment.unit
    pair = ""
    if alignment.sensor_name is not None or alignment.reference_name is not None:
        pair = f" of {alignment.sensor_name!r} to {alignment.reference_name!r}"
    lines = [
        f"Alignment{pair}: {alignment.model} model, method {alignment.method!r}, "
        f"{_DIRECTIONS[alignment.model]}",
    ]
    if rows_read is not None:
        skipped = "" if not rows_skipped else f", {rows_skipped} skipped (missing or non-finite)"
        lines.append(f"  rows: {rows_read} read, {alignment.n_samples} used{skipped}")
    else:
        lines.append(f"  samples used: {alignment.n_samples}")
    stderr = alignment.stderr
    matrix_stderr = stderr if alignment.model in ("linear", "affine") else None
    lines.append("  matrix H" + (" (± standard error)" if matrix_stderr is not None else "") + ":")
    lines += _matrix_lines(alignment.matrix, matrix_stderr)
    if alignment.model == "affine":
        offset = ", ".join(f"{value:+.4f}" for value in alignment.offset)
        offset_error = ""
        if stderr is not None:
            offset_error = " ± (" + ", ".join(f"{value:.2g}" for value in stderr[9:]) + ")"
        lines.append(f"  offset: ({offset}){offset_error} {unit}")
    angles = np.rad2deg(alignment.euler)
    names = ("alpha", "beta", "gamma")
    angle_text = ", ".join(
        f"{name} {value:+.5f}°" for name, value in zip(names, angles, strict=True)
    )
    if alignment.model == "rotation" and stderr is not None:
        errors = np.rad2deg(stderr)
        angle_text = ", ".join(
            f"{name} {value:+.5f}° ± {error:.1e}°"
            for name, value, error in zip(names, angles, errors, strict=True)
        )
    qualifier = "" if alignment.model == "rotation" else " (of the nearest rotation)"
    lines.append(f"  Euler angles Rz·Ry·Rx{qualifier}: {angle_text}")
    if residual_rms_before is not None:
        before = ", ".join(f"{value:.4g}" for value in residual_rms_before)
        lines.append(f"  RMS reference − sensor before: ({before}) {unit}")
    after = ", ".join(f"{value:.4g}" for value in alignment.residual_rms)
    lines.append(f"  RMS reference − corrected after: ({after}) {unit}")
    lines.append(f"  excitation condition number: {alignment.condition_number:.3g} (1 is ideal)")
    for warning in alignment.warnings:
        lines.append(f"  warning: {warning}")
    return "\n".join(lines)
