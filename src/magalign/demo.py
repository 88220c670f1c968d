"""The main job: the paper's §3 experiment reproduced, with direct least squares beside it.

A sensor pair is turned through ``samples`` orientations over the sphere in a 50,000 nT field,
misaligned by Table 1's matrix, with noise on both sensors; the matrix is estimated by the
paper's method (Eq. 5-8) and by direct least squares; the Table-1-style comparison, the paper's
Figure 3 and the fitted calibrations are written to a folder.
"""

from __future__ import annotations

import csv
import io
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import write_text_atomically
from magalign.calibration.alignment import Alignment
from magalign.calibration.document import save
from magalign.errors import option
from magalign.estimators.alignment import fit_alignment
from magalign.models import MATRIX_NAMES
from magalign.simulation import TABLE1_MATRIX, Simulation, simulate

__all__ = [
    "DEFAULT_NOISE",
    "DEFAULT_SAMPLES",
    "DEMO_STEPS",
    "PAPER_ACCURACY",
    "DemoResult",
    "run_demo",
]

PAPER_ACCURACY = 1e-4
"""The accuracy the paper states for its estimate of each element of H (§4)."""

# 1 nT per component on each sensor: a fluxgate's own noise is tens of pT, but mounting,
# temperature drift and electronics in a real array recording leave about 1 nT.
DEFAULT_NOISE = 1.0
DEFAULT_SAMPLES = 2000
DEFAULT_SEED = 0
MIN_SAMPLES = 7
"""The fewest orientations the demo takes: the misalignment matrix has 9 entries, and the
paper's method (which fits the squared rows) needs one orientation more than its unknowns to
measure the noise behind its error bars."""

CSV_NAME, MARKDOWN_NAME, FIGURE_NAME = "table1.csv", "table1.md", "figure3.png"
CALIBRATION_NAME, PAPER_CALIBRATION_NAME = "calibration.json", "calibration-paper-method.json"


@dataclass(frozen=True, eq=False)
class DemoResult:
    """What :func:`run_demo` computed and wrote.

    Attributes
    ----------
    simulation : Simulation
        The simulated recording.
    paper : Alignment
        The paper's estimate (``method="quadratic"``).
    lstsq : Alignment
        Direct least squares (``method="lstsq"``).
    files : dict of str to pathlib.Path
        The files written, by role.
    verdict : str
        One line against the paper's stated accuracy.
    """

    simulation: Simulation
    paper: Alignment
    lstsq: Alignment
    files: dict[str, Path]
    verdict: str

    @property
    def paper_error(self) -> float:
        """Largest absolute error of the paper's estimate over the nine elements."""
        return float(np.abs(self.paper.matrix - self.simulation.truth.matrix).max())

    @property
    def lstsq_stderr(self) -> NDArray[np.float64]:
        """The least-squares standard errors, ``(9,)``; NaN where none could be given."""
        stderr = self.lstsq.stderr
        return np.full(9, np.nan) if stderr is None else stderr

    @property
    def lstsq_error(self) -> float:
        """Largest absolute error of the least-squares estimate over the nine elements."""
        return float(np.abs(self.lstsq.matrix - self.simulation.truth.matrix).max())


def _table_rows(result: DemoResult) -> list[tuple[str, list[float]]]:
    truth = result.simulation.truth.matrix.ravel()
    paper, lstsq = result.paper.matrix.ravel(), result.lstsq.matrix.ravel()
    return [
        ("True", list(truth)),
        ("Paper's method (Eq. 8)", list(paper)),
        ("  |error|", list(np.abs(paper - truth))),
        ("Least squares", list(lstsq)),
        ("  |error|", list(np.abs(lstsq - truth))),
        ("  reported std. error", list(result.lstsq_stderr)),
    ]


def _format_value(value: float, label: str) -> str:
    return f"{value:.2e}" if label.startswith("  ") else f"{value:.6f}"


def format_table(result: DemoResult) -> str:
    """The Table-1-style comparison as fixed-width text."""
    rows = _table_rows(result)
    width = max(len(label) for label, _ in rows)
    lines = [" " * width + "".join(f"{name:>11}" for name in MATRIX_NAMES)]
    for label, values in rows:
        cells = "".join(f"{_format_value(value, label):>11}" for value in values)
        lines.append(f"{label:<{width}}{cells}")
    return "\n".join(lines)


def _cell(text: str) -> str:
    """A Markdown table cell: its pipes escaped, so that ``|error|`` does not split it."""
    return text.replace("\\", "\\\\").replace("|", "\\|")


def _markdown(result: DemoResult, header: str) -> str:
    lines = [
        "# Table 1 reproduced",
        "",
        header,
        "",
        "| | " + " | ".join(MATRIX_NAMES) + " |",
        "|---|" + "---:|" * len(MATRIX_NAMES),
    ]
    for label, values in _table_rows(result):
        cells = " | ".join(_format_value(value, label) for value in values)
        lines.append(f"| {_cell(label.strip())} | {cells} |")
    lines += ["", result.verdict, ""]
    return "\n".join(lines)


def _csv(result: DemoResult) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        [
            "parameter",
            "true",
            "paper_estimate",
            "paper_abs_error",
            "lstsq_estimate",
            "lstsq_abs_error",
            "lstsq_stderr",
        ]
    )
    truth = result.simulation.truth.matrix.ravel()
    paper, lstsq = result.paper.matrix.ravel(), result.lstsq.matrix.ravel()
    for index, name in enumerate(MATRIX_NAMES):
        writer.writerow(
            [
                name,
                repr(float(truth[index])),
                repr(float(paper[index])),
                repr(float(abs(paper[index] - truth[index]))),
                repr(float(lstsq[index])),
                repr(float(abs(lstsq[index] - truth[index]))),
                repr(float(result.lstsq_stderr[index])),
            ]
        )
    return buffer.getvalue()


def _verdict(paper_errors: np.ndarray, lstsq_errors: np.ndarray) -> str:
    def judged(name: str, errors: np.ndarray) -> str:
        largest = float(np.abs(errors).max())
        word = "within" if largest <= PAPER_ACCURACY else "OUTSIDE"
        return f"{name} {word} it (largest error {largest:.2e})"

    def rms(errors: np.ndarray) -> float:
        return float(np.sqrt(np.mean(errors**2)))

    return (
        f"Verdict against the paper's stated accuracy of {PAPER_ACCURACY:g}: "
        f"{judged('paper method', paper_errors)}, {judged('least squares', lstsq_errors)}; "
        f"RMS error {rms(paper_errors):.2e} (paper) against {rms(lstsq_errors):.2e} "
        "(least squares)."
    )


# Steps of the demo reported to a progress callback once its report is printed (a line drawn
# before would be interleaved with it): the tables and calibrations written, the figure drawn.
DEMO_STEPS = 2


def _step(progress: Callable[[int], None] | None, done: int) -> None:
    if progress is not None:
        progress(done)


def run_demo(
    out_dir: str | os.PathLike[str] = "magalign-demo",
    *,
    noise: float = DEFAULT_NOISE,
    samples: int = DEFAULT_SAMPLES,
    seed: int = DEFAULT_SEED,
    stream: TextIO | None = None,
    progress: Callable[[int], None] | None = None,
) -> DemoResult:
    """Reproduce the paper's Table 1 and Figure 3, and write them into ``out_dir``.

    Parameters
    ----------
    out_dir : str or os.PathLike, optional
        Folder for ``table1.csv``, ``table1.md``, ``figure3.png`` and the calibrations; created
        if missing. Files of an earlier run are replaced.
    noise : float, optional
        Noise standard deviation on each component of each sensor, nT.
    samples : int, optional
        Number of orientations.
    seed : int, optional
        Seed of the simulation.
    stream : file-like, optional
        Where the report is printed (default standard output).
    progress : callable, optional
        Called with the steps done so far, out of `DEMO_STEPS`.

    Returns
    -------
    DemoResult
    """
    stream = sys.stdout if stream is None else stream
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"{option('seed')} must be a whole number 0 or more, got {seed!r}.")
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer):
        raise ValueError(f"{option('samples')} must be a whole number, got {samples!r}.")
    if samples < MIN_SAMPLES:
        raise ValueError(
            f"The demo turns the sensors through at least {MIN_SAMPLES} orientations, got "
            f"{samples}: the misalignment has 9 entries to find and the paper's method needs "
            f"orientations to spare to measure the noise; give "
            f"{option('samples', str(MIN_SAMPLES))} or more (default {DEFAULT_SAMPLES})."
        )
    simulation = simulate(samples, misalignment=TABLE1_MATRIX, noise=noise, rng=seed)
    paper = fit_alignment(simulation.reference, simulation.sensor, method="quadratic")
    lstsq = fit_alignment(simulation.reference, simulation.sensor, method="lstsq")
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    files = {
        "table (CSV)": folder / CSV_NAME,
        "table (Markdown)": folder / MARKDOWN_NAME,
        "Figure 3": folder / FIGURE_NAME,
        "calibration (least squares)": folder / CALIBRATION_NAME,
        "calibration (paper's method)": folder / PAPER_CALIBRATION_NAME,
    }
    verdict = _verdict(paper.matrix - TABLE1_MATRIX, lstsq.matrix - TABLE1_MATRIX)
    result = DemoResult(simulation, paper, lstsq, files, verdict)
    field = float(np.linalg.norm(simulation.truth.field))
    header = (
        f"The paper's §3 experiment: a sensor pair turned through {samples} orientations over "
        f"the sphere in a uniform {field:,.0f} nT field, misaligned by Table 1's matrix, with "
        f"{noise:g} nT of Gaussian noise on every component of both sensors (seed {seed}; "
        f"change with {option('noise')}, {option('samples')}, {option('seed')})."
    )
    print(header, file=stream)
    print(file=stream)
    print(format_table(result), file=stream)
    print(file=stream)
    floor = noise * np.sqrt(1.0 + (TABLE1_MATRIX**2).sum(axis=1))  # residual n_r - H n_s
    print(
        "Residual RMS after correction (x, y, z): "
        + ", ".join(f"{value:.3f}" for value in lstsq.residual_rms)
        + " nT; expected from the noise alone: "
        + ", ".join(f"{value:.3f}" for value in floor)
        + " nT.",
        file=stream,
    )
    print(verdict, file=stream)

    write_text_atomically(files["table (CSV)"], _csv(result))
    write_text_atomically(files["table (Markdown)"], _markdown(result, header))
    save(lstsq, files["calibration (least squares)"])
    save(paper, files["calibration (paper's method)"])
    _step(progress, 1)
    from magalign.figures import plot_differences

    before = simulation.reference - simulation.sensor
    after = simulation.reference - lstsq.apply(simulation.sensor)
    plot_differences(
        before,
        after,
        files["Figure 3"],
        title="Figure 3 reproduced: reference − sensor before and after alignment (least squares)",
    )
    _step(progress, DEMO_STEPS)
    print(file=stream)
    for role, path in files.items():
        print(f"wrote {path}  ({role})", file=stream)
    return result
