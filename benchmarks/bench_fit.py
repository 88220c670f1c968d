"""Speed and memory of ``fit_alignment``, measured side by side in one run.

For each number of samples N, every model and method is timed against, on the same arrays:

- the floor: one numpy pass over the data, ``reference.sum() + sensor.sum()`` (memory bandwidth);
- ``numpy.linalg.lstsq`` on the same least-squares problem (``sensor`` or ``[sensor, 1]``
  against ``reference``).

Times are the best of several repeats; ratios are what to read (fit ÷ floor, lstsq ÷ fit).
Peak memory is the largest allocation ``tracemalloc`` sees during one fit, beyond the inputs.

Run: ``make bench`` or ``python benchmarks/bench_fit.py [--max-exponent 7] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
import warnings
from collections.abc import Callable

import numpy as np

import magalign as ma

CASES = (("linear", "lstsq"), ("affine", "lstsq"), ("rotation", "lstsq"), ("linear", "quadratic"))
TARGET_FLOOR_RATIO = 3.0  # linear, affine, rotation at N = 1e7
TARGET_LSTSQ_SPEEDUP = 3.0


def best_time(function: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


def peak_memory(function: Callable[[], object]) -> float:
    """Peak of traced allocations during ``function``, MiB."""
    tracemalloc.start()
    try:
        function()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 2**20


def recording(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A realistic pair: 1° misalignment, 2% gain, 200 nT offset, 1 nT noise, 50,000 nT."""
    directions = rng.standard_normal((n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    sensor = 50_000.0 * directions
    matrix = ma.euler_to_matrix(1.0, -0.5, 0.7, degrees=True) * 1.02
    reference = sensor @ matrix.T + np.array([200.0, -150.0, 80.0])
    sensor += rng.normal(0.0, 1.0, sensor.shape)
    reference += rng.normal(0.0, 1.0, reference.shape)
    return reference, sensor


def numpy_lstsq(reference: np.ndarray, sensor: np.ndarray, model: str) -> np.ndarray:
    design = sensor if model != "affine" else np.column_stack([sensor, np.ones(len(sensor))])
    return np.linalg.lstsq(design, reference, rcond=None)[0]


def measure(
    reference: np.ndarray, sensor: np.ndarray, repeats: int
) -> list[tuple[str, str, float, float]]:
    """Print one table row per case; return (model, method, fit/floor, lstsq/fit) for each."""
    n = len(sensor)
    input_mib = (reference.nbytes + sensor.nbytes) / 2**20
    floor = best_time(lambda: reference.sum() + sensor.sum(), repeats + 2)
    results = []
    for model, method in CASES:

        def fit(model: str = model, method: str = method) -> ma.Alignment:
            return ma.fit_alignment(reference, sensor, model=model, method=method)

        elapsed = best_time(fit, repeats)
        peak = peak_memory(fit)
        speedup = float("nan")
        baseline_text = speedup_text = f"{'-':>9}"
        if method == "lstsq":
            baseline = best_time(
                lambda model=model: numpy_lstsq(reference, sensor, model), max(1, repeats - 1)
            )
            speedup = baseline / elapsed
            baseline_text, speedup_text = f"{baseline * 1e3:9.1f}", f"{speedup:9.1f}"
        ratio = elapsed / floor
        print(
            f"{n:>10} {model + '/' + method:<19} {elapsed * 1e3:9.1f} {floor * 1e3:9.2f} "
            f"{ratio:9.2f} {baseline_text} {speedup_text} {peak:9.2f} {input_mib:9.1f}",
            flush=True,
        )
        results.append((model, method, ratio, speedup))
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-exponent", type=int, default=7, help="largest N is 10**this")
    parser.add_argument("--repeats", type=int, default=3, help="timing repeats (best is kept)")
    arguments = parser.parse_args()
    rng = np.random.default_rng(20261214)
    warnings.simplefilter("ignore", ma.CalibrationWarning)

    header = (
        f"{'N':>10} {'model/method':<19} {'fit ms':>9} {'floor ms':>9} {'fit/floor':>9} "
        f"{'lstsq ms':>9} {'lstsq/fit':>9} {'peak MiB':>9} {'input MiB':>9}"
    )
    print(header)
    print("-" * len(header))
    verdicts = []
    for exponent in range(4, arguments.max_exponent + 1):
        reference, sensor = recording(10**exponent, rng)
        for model, method, ratio, speedup in measure(reference, sensor, arguments.repeats):
            if exponent == 7 and method == "lstsq":
                verdicts.append((model, ratio, speedup))
    if verdicts:
        print()
        for model, ratio, speedup in verdicts:
            floor_ok = "meets" if ratio <= TARGET_FLOOR_RATIO else "MISSES"
            lstsq_ok = "meets" if speedup >= TARGET_LSTSQ_SPEEDUP else "MISSES"
            print(
                f"N=1e7 {model:<8}: {ratio:.2f}x the floor ({floor_ok} the {TARGET_FLOOR_RATIO:g}x "
                f"target), {speedup:.1f}x faster than numpy.linalg.lstsq ({lstsq_ok} the "
                f"{TARGET_LSTSQ_SPEEDUP:g}x target)"
            )


if __name__ == "__main__":
    main()
