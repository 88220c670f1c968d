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

The last tables are those of the default method (``method="tls"``, the noise ratio measured
from the rows' own differences): a pair turning smoothly (``ma.simulate_turning``, rows in time
order, so that the noise can be measured), linear model, N from 1e3 to 1e5 and field ÷ noise
from 1e2 to 1e6, with both sensors equally noisy, the sensor exact, and the reference exact.
Each cell is the default's RMS error ÷ bound beside least squares', over ``--eiv-trials``
seeded recordings (default 200: a Monte Carlo standard error of about 1.7 % of a ratio, about
``0.24 / sqrt(trials)`` for nine parameters). The target: the default within 5 % of the bound
everywhere.

Run: ``.venv/bin/python benchmarks/bench_accuracy.py [--trials 2000] [--samples 1000]
[--eiv-trials 200]``, or ``--quick`` (200 trials, 40 for the default's tables: half a minute).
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
DEFAULT_CASE = ("linear", "tls")  # ma.DEFAULT_METHOD, the linear model's default
# The target for the default method: RMS error within 5% of the bound.
TARGET_EFFICIENCY = 1.05
GROWTH_SAMPLES = (1_000, 10_000, 100_000)
# The default method's tables: a smooth turn read at 100 Hz, the noise on one side or both.
EIV_SAMPLES = (1_000, 10_000, 100_000)
EIV_SCENARIOS = {
    "both sensors noisy": (1.0, 1.0),  # (reference, sensor) noise in units of field ÷ SNR
    "sensor exact": (1.0, 0.0),
    "reference exact": (0.0, 1.0),
}
EIV_MATRIX = 1.02 * ROTATION  # a 2 % gain: not a rotation, so the linear model is needed
EIV_METHODS = ("tls", "lstsq")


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


@dataclass
class EivCell:
    """The default and least squares over the trials of one scenario, SNR and N."""

    tallies: dict[str, Tally] = field(default_factory=lambda: {m: Tally() for m in EIV_METHODS})
    models: dict[str, int] = field(default_factory=dict)
    ratios: list[float] = field(default_factory=list)


def run_default(scenario: str, snr: float, samples: int, trials: int) -> EivCell:
    """Fit ``trials`` turning recordings by the default method and by least squares."""
    reference_scale, sensor_scale = EIV_SCENARIOS[scenario]
    sigma = FIELD_NT / snr
    reference_noise, sensor_noise = reference_scale * sigma, sensor_scale * sigma
    exact = ma.simulate_turning(samples, rate_hz=100.0, misalignment=EIV_MATRIX, field=FIELD_NT)
    bound = ma.crlb(
        exact.sensor, noise=sensor_noise, reference_noise=reference_noise, matrix=EIV_MATRIX
    )
    stream = list(EIV_SCENARIOS).index(scenario)
    cell = EivCell()
    for trial in range(trials):
        rng = np.random.default_rng([SEED, 10 + stream, int(np.log10(snr)), samples, trial])
        reference = exact.reference + rng.normal(0.0, 1.0, exact.reference.shape) * reference_noise
        sensor = exact.sensor + rng.normal(0.0, 1.0, exact.sensor.shape) * sensor_noise
        for method in EIV_METHODS:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ma.CalibrationWarning)
                fit = ma.fit_alignment(reference, sensor, method=method)
            cell.tallies[method].add(fit.parameters - EIV_MATRIX.ravel(), bound)
            if method == "tls":
                name = str(fit.noise_model)
                cell.models[name] = cell.models.get(name, 0) + 1
                cell.ratios.append(float(fit.noise_ratio or 0.0))
    return cell


def print_default_tables(trials: int) -> tuple[float, float, int]:
    """The default's tables; the worst ratio to the bound, its standard error, and how many
    cells exceed the target by more than three standard errors."""
    worst, worst_error, beyond = 0.0, 0.0, 0
    for scenario in EIV_SCENARIOS:
        print(
            f"\nDefault method (tls, ratio measured) ÷ least squares, linear model, smooth turn "
            f"at 100 Hz, {scenario}: RMS error ÷ Cramér-Rao bound, default / lstsq "
            f"({trials} trials each)\n"
        )
        print("| N | " + " | ".join(f"field ÷ noise {snr:.0e}" for snr in SNRS) + " |")
        print("|---:|" + "---:|" * len(SNRS))
        assumed: dict[str, list[float]] = {}
        for samples in EIV_SAMPLES:
            cells = []
            for snr in SNRS:
                cell = run_default(scenario, snr, samples, trials)
                default, default_error = cell.tallies["tls"].efficiency()
                lstsq, _ = cell.tallies["lstsq"].efficiency()
                if default > worst:
                    worst, worst_error = default, default_error
                beyond += int(default - 3.0 * default_error > TARGET_EFFICIENCY)
                cells.append(f"{default:.3f} / {lstsq:.3f}")
                for name in cell.models:
                    assumed.setdefault(name, []).append(float(np.median(cell.ratios)))
            print(f"| {samples} | " + " | ".join(cells) + " |")
        seen = "; ".join(
            f"{name}, median sensor ÷ reference noise per cell {min(r):.3g} to {max(r):.3g}"
            for name, r in sorted(assumed.items())
        )
        print(f"\nNoise model the default assumed: {seen}.")
    return worst, worst_error, beyond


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
    parser.add_argument(
        "--eiv-trials", type=int, default=200, help="recordings per cell of the default's tables"
    )
    parser.add_argument(
        "--quick", action="store_true", help="200 trials, 40 per cell of the default's tables"
    )
    arguments = parser.parse_args()
    trials, samples = arguments.trials, arguments.samples
    eiv_trials = arguments.eiv_trials
    if arguments.quick:
        trials, eiv_trials = 200, 40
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
        f"\nDefault method (linear tls, rows out of time order: equal noise assumed): worst RMS "
        f"error ÷ bound {worst_default:.3f}, {verdict} the target of {TARGET_EFFICIENCY:.2f} at "
        f"N = {samples}."
    )
    worst_eiv, error_eiv, beyond = print_default_tables(eiv_trials)
    cells = len(EIV_SCENARIOS) * len(EIV_SAMPLES) * len(SNRS)
    print(
        f"\nDefault method on the turning pair, N = 1e3 to 1e5, field ÷ noise 1e2 to 1e6, both "
        f"sensors noisy and either exact: worst RMS error ÷ bound {worst_eiv:.3f} ± "
        f"{error_eiv:.3f} (the largest of {cells} cells, each ± Monte Carlo standard error); "
        f"{beyond} of them beyond the target of {TARGET_EFFICIENCY:.2f} by more than three "
        "standard errors."
    )
    print(f"Run time {time.perf_counter() - start:.0f} s.")


if __name__ == "__main__":
    main()
