"""Accuracy of every alignment method against the Cramér-Rao bound, and its bias, against SNR.

For each signal-to-noise ratio (field ÷ noise, the same noise on every component of both
sensors) from 1e2 (MEMS sensors) to 1e6, TRIALS seeded recordings of N samples in a
50,000 nT field are fitted by every method, and each fit's error against the truth is compared
with the Cramér-Rao bound of its model (``magalign.crlb``) for that trial's noise-free readings:

- efficiency: RMS error over trials and parameters ÷ RMS of the bound,
  ``sqrt(Σ_t |e_t|² / Σ_t tr B_t)``; 1 is the best any unbiased estimator can do;
- bias: the mean error of each parameter over the trials ÷ the bound's standard error of one
  fit; the table gives the parameter with the largest magnitude. With no bias this is noise of
  about ``±1/sqrt(TRIALS)`` per parameter.

Two recordings: a calibrated pair (a rotation of 1°, -0.5°, 0.7°), fitted by every model and
method, and the paper's Table 1 matrix (not a rotation), fitted by the linear model's methods.
A third table shows the least-squares bias growing with N at SNR 1e2, where the errors-in-
variables fit stays on the bound.

Run: ``.venv/bin/python benchmarks/bench_accuracy.py [--trials 2000] [--samples 1000]``.
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

import magalign as ma
from magalign.estimators.bound import Bound

FIELD_NT = 50_000.0
SNRS = (1e2, 1e3, 1e4, 1e5, 1e6)
SEED = 20_250_504
ROTATION = ma.euler_to_matrix(1.0, -0.5, 0.7, degrees=True)
ROTATION_ANGLES = ma.matrix_to_euler(ROTATION)
ROTATION_CASES = (
    ("linear", "lstsq"),
    ("linear", "tls"),
    ("linear", "quadratic"),
    ("rotation", "lstsq"),
    ("rotation", "tls"),
)
TABLE1_CASES = (("linear", "lstsq"), ("linear", "tls"), ("linear", "quadratic"))
DEFAULT_CASE = ("linear", "lstsq")
# The target for the default method: RMS error within 5% of the bound.
TARGET_EFFICIENCY = 1.05
GROWTH_SAMPLES = (1_000, 10_000, 100_000)


@dataclass
class Tally:
    """Errors and bounds of one method over the trials."""

    squared_errors: list[float] = field(default_factory=list)
    bound_traces: list[float] = field(default_factory=list)
    errors: list[np.ndarray] = field(default_factory=list)
    bound_variances: list[np.ndarray] = field(default_factory=list)
    failures: int = 0

    def add(self, error: np.ndarray, bound: Bound) -> None:
        variances = np.diag(bound.covariance)
        self.squared_errors.append(float(error @ error))
        self.bound_traces.append(float(variances.sum()))
        self.errors.append(error)
        self.bound_variances.append(variances)

    def efficiency(self) -> tuple[float, float]:
        """RMS error ÷ RMS bound, and its standard error (delta method over trials)."""
        squared = np.array(self.squared_errors)
        ratio = float(np.sqrt(squared.mean() / np.mean(self.bound_traces)))
        relative = squared.std(ddof=1) / (np.sqrt(len(squared)) * squared.mean())
        return ratio, ratio * relative / 2

    def bias(self, names: tuple[str, ...]) -> tuple[float, str]:
        """Largest mean error ÷ bound stderr over the parameters, and that parameter."""
        z = np.mean(self.errors, axis=0) / np.sqrt(np.mean(self.bound_variances, axis=0))
        worst = int(np.argmax(np.abs(z)))
        return float(z[worst]), names[worst]


def parameters(model: str, matrix: np.ndarray) -> np.ndarray:
    return ROTATION_ANGLES if model == "rotation" else matrix.ravel()


def run(
    matrix: np.ndarray,
    cases: tuple[tuple[str, str], ...],
    snr: float,
    trials: int,
    samples: int,
    stream: int,
) -> dict[tuple[str, str], Tally]:
    """Fit ``trials`` recordings of ``matrix`` at ``snr`` by every case."""
    noise = FIELD_NT / snr
    tallies = {case: Tally() for case in cases}
    models = {model for model, _ in cases}
    for trial in range(trials):
        rng = np.random.default_rng([SEED, stream, int(np.log10(snr)), samples, trial])
        exact = ma.simulate(samples, misalignment=matrix, field=FIELD_NT, rng=rng)
        reference = exact.reference + rng.normal(0.0, noise, exact.reference.shape)
        sensor = exact.sensor + rng.normal(0.0, noise, exact.sensor.shape)
        bounds = {
            model: ma.crlb(exact.sensor, noise=noise, model=model, matrix=matrix)
            for model in models
        }
        for model, method in cases:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ma.CalibrationWarning)
                    fit = ma.fit_alignment(reference, sensor, model=model, method=method)
            except (ma.FitError, ma.DegenerateDataError):
                tallies[(model, method)].failures += 1
                continue
            error = fit.parameters - parameters(model, matrix)
            tallies[(model, method)].add(error, bounds[model])
    return tallies


def label(case: tuple[str, str]) -> str:
    model, method = case
    return f"{model} {method}" + (" (paper)" if method == "quadratic" else "")


def print_tables(
    title: str,
    results: dict[float, dict[tuple[str, str], Tally]],
    cases: tuple[tuple[str, str], ...],
) -> None:
    header = "| field ÷ noise | " + " | ".join(label(case) for case in cases) + " |"
    rule = "|---:|" + "---:|" * len(cases)
    print(f"\n{title}: RMS error ÷ Cramér-Rao bound (± Monte Carlo standard error)\n")
    print(header)
    print(rule)
    for snr, tallies in results.items():
        cells = []
        for case in cases:
            tally = tallies[case]
            ratio, error = tally.efficiency()
            failed = f", {tally.failures} failed" if tally.failures else ""
            cells.append(f"{ratio:.3f} ± {error:.3f}{failed}")
        print(f"| {snr:.0e} | " + " | ".join(cells) + " |")
    print(f"\n{title}: bias, largest mean error ÷ bound stderr (parameter)\n")
    print(header)
    print(rule)
    for snr, tallies in results.items():
        cells = []
        for case in cases:
            value, name = tallies[case].bias(ma.PARAMETER_NAMES[case[0]])
            cells.append(f"{value:+.3f} ({name})")
        print(f"| {snr:.0e} | " + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=2000, help="recordings per SNR")
    parser.add_argument("--samples", type=int, default=1000, help="samples per recording")
    arguments = parser.parse_args()
    trials, samples = arguments.trials, arguments.samples
    start = time.perf_counter()
    print(
        f"{trials} trials of N = {samples} samples, {FIELD_NT:.0f} nT field, equal noise on "
        f"both sensors; bias resolution ±{1 / np.sqrt(trials):.3f} stderr per parameter."
    )

    scenarios = (
        ("Rotation of (1°, -0.5°, 0.7°)", ROTATION, ROTATION_CASES),
        ("Table 1 matrix", ma.TABLE1_MATRIX, TABLE1_CASES),
    )
    worst_default = 0.0
    for stream, (title, matrix, cases) in enumerate(scenarios):
        results = {snr: run(matrix, cases, snr, trials, samples, stream) for snr in SNRS}
        print_tables(title, results, cases)
        worst_default = max(
            worst_default, *(tallies[DEFAULT_CASE].efficiency()[0] for tallies in results.values())
        )

    growth_trials = max(trials // 10, 20)
    growth_cases = (("linear", "lstsq"), ("linear", "tls"))
    print(
        f"\nRotation, field ÷ noise = 1e2: the least-squares bias grows with N "
        f"({growth_trials} trials each)\n"
    )
    print("| N | lstsq RMS ÷ bound | tls RMS ÷ bound | lstsq bias ÷ stderr | tls bias ÷ stderr |")
    print("|---:|---:|---:|---:|---:|")
    for n in GROWTH_SAMPLES:
        tallies = run(ROTATION, growth_cases, 1e2, growth_trials, n, len(scenarios))
        cells = [f"{tallies[case].efficiency()[0]:.3f}" for case in growth_cases]
        cells += [
            f"{tallies[case].bias(ma.PARAMETER_NAMES['linear'])[0]:+.2f}" for case in growth_cases
        ]
        print(f"| {n} | " + " | ".join(cells) + " |")

    verdict = "within" if worst_default <= TARGET_EFFICIENCY else "NOT within"
    print(
        f"\nDefault method (linear lstsq): worst RMS error ÷ bound {worst_default:.3f}, "
        f"{verdict} the target of {TARGET_EFFICIENCY:.2f} at N = {samples}."
    )
    print(f"Run time {time.perf_counter() - start:.0f} s.")


if __name__ == "__main__":
    main()
