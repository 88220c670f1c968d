"""Robustness to spikes, side by side in one run: clean fit, plain least squares, Huber, Tukey.

A fraction of the samples (default 5 %) has a spike of ±1000 nT on every component of the
reference (alignment) or of the raw readings (intrinsic calibration). Printed: the RMS error of
the estimate over seeded trials, each method's ratio to the clean fit's, and how many of the
spiked samples the robust fits report as outliers.

Run: ``python benchmarks/bench_robust.py [--trials 50] [--fraction 0.05]``.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

import magalign as ma
from magalign import fit_alignment_robust, fit_intrinsic_robust


def spike(values: np.ndarray, fraction: float, rng: np.random.Generator):
    values = values.copy()
    count = int(fraction * len(values))
    rows = rng.choice(len(values), count, replace=False)
    values[rows] += rng.choice([-1.0, 1.0], (count, 3)) * 1000.0
    return values, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--fraction", type=float, default=0.05)
    arguments = parser.parse_args()
    warnings.simplefilter("ignore", ma.CalibrationWarning)
    rng = np.random.default_rng(20261214)
    rows = []
    for model in ("linear", "rotation"):
        errors = {name: [] for name in ("clean", "plain", "huber", "tukey")}
        found = {"huber": [], "tukey": []}
        for trial in range(arguments.trials):
            sim = ma.simulate(2000, misalignment=np.deg2rad([1.0, -0.5, 0.7]), noise=1.0, rng=trial)
            reference, spiked = spike(sim.reference, arguments.fraction, rng)
            truth = sim.truth.matrix

            def error(matrix: np.ndarray, truth: np.ndarray = truth) -> float:
                return float(np.sqrt(np.mean((matrix - truth) ** 2)))

            errors["clean"].append(
                error(ma.fit_alignment(sim.reference, sim.sensor, model=model).matrix)
            )
            errors["plain"].append(
                error(ma.fit_alignment(reference, sim.sensor, model=model).matrix)
            )
            for loss in ("huber", "tukey"):
                robust = fit_alignment_robust(reference, sim.sensor, model=model, loss=loss)
                errors[loss].append(error(robust.result.matrix))
                found[loss].append(np.isin(spiked, np.flatnonzero(robust.outliers)).mean())
        rows.append((f"alignment, {model}", errors, found))
    errors = {name: [] for name in ("clean", "plain", "huber", "tukey")}
    found = {"huber": [], "tukey": []}
    for trial in range(arguments.trials):
        array = ma.simulate_array(3000, sensors=2, noise=0.5, rng=trial)
        truth = array.truth["s2"].offset
        raw, spiked = spike(array.readings["s2"], arguments.fraction, rng)

        def offset_error(fit: ma.Intrinsic, truth: np.ndarray = truth) -> float:
            return float(np.sqrt(np.mean((fit.offset - truth) ** 2)))

        errors["clean"].append(offset_error(ma.fit_intrinsic(array.readings["s2"], field=5e4)))
        errors["plain"].append(offset_error(ma.fit_intrinsic(raw, field=5e4)))
        for loss in ("huber", "tukey"):
            robust = fit_intrinsic_robust(raw, field=5e4, loss=loss)
            errors[loss].append(offset_error(robust.result))
            found[loss].append(np.isin(spiked, np.flatnonzero(robust.outliers)).mean())
    rows.append(("intrinsic offset (nT)", errors, found))

    print(f"{arguments.trials} trials, {arguments.fraction:.0%} of samples spiked by ±1000 nT")
    header = (
        f"{'fit':<24} {'clean RMS':>10} {'plain ÷ clean':>14} {'huber ÷ clean':>14} "
        f"{'tukey ÷ clean':>14} {'spikes found (huber, tukey)':>28}"
    )
    print(header)
    print("-" * len(header))
    for name, errors, found in rows:
        clean = np.sqrt(np.mean(np.square(errors["clean"])))

        def ratio(key: str, errors: dict = errors, clean: float = clean) -> float:
            return float(np.sqrt(np.mean(np.square(errors[key]))) / clean)

        spikes = f"{np.mean(found['huber']):.1%}, {np.mean(found['tukey']):.1%}"
        print(
            f"{name:<24} {clean:>10.3g} {ratio('plain'):>14.1f} {ratio('huber'):>14.2f} "
            f"{ratio('tukey'):>14.2f} {spikes:>28}"
        )


if __name__ == "__main__":
    main()
