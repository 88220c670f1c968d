"""Speed and memory of ``fit_alignment``, measured side by side in one run.

For each number of samples N, every model and method is timed against, on the same arrays:

- the floor: one numpy pass over the data, ``reference.sum() + sensor.sum()`` (memory bandwidth);
- ``numpy.linalg.lstsq`` on the same least-squares problem (``sensor`` or ``[sensor, 1]``
  against ``reference``).

Times are the best of several repeats; ratios are what to read (fit ÷ floor, lstsq ÷ fit).
Peak memory is the largest allocation ``tracemalloc`` sees during one fit, beyond the inputs.

With ``--against REV``, the code of the git revision ``REV`` is timed against the code of the
working tree instead, on the same arrays: that revision's ``src`` is extracted into a temporary
folder, and child processes (``fit_child.py``) each import one of the two packages and map the
arrays from the same ``.npy`` files. For each N there are ``--repeats`` rounds (default 9); each
round starts a new pair of children, old and new, on the same processor, and times one fit of
every case in each, the two alternating (old first in one round, new first in the next), after
a warm-up on a few rows; a child is idle while the other fits. The table gives the best time of
each over the rounds, new ÷ old of the bests, and the median and range of new ÷ old within a
round (how much the machine's noise moves one comparison); the verdict is whether every new ÷
old of the bests at the largest N is within 1.05 (no slower than before, ±5 %). The largest
difference between the two fitted matrices shows that both did the same work. ``--against
HEAD`` on a working tree without changes to ``src`` times the same code on both sides: its
ratios show what the machine's noise alone gives.

Run: ``make bench`` or ``python benchmarks/bench_fit.py [--max-exponent 7] [--repeats 3]``;
``python benchmarks/bench_fit.py --against 8fcd21f`` to compare with the code before the
restructuring into layers.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
import tracemalloc
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

import magalign as ma
from magalign.reductions import _kernels

CASES = (("linear", "lstsq"), ("affine", "lstsq"), ("rotation", "lstsq"), ("linear", "quadratic"))
TARGET_FLOOR_RATIO = 3.0  # linear, affine, rotation at N = 1e7
TARGET_LSTSQ_SPEEDUP = 3.0
TARGET_AGAINST_RATIO = 1.05  # new ÷ old at the largest N, with --against
REPOSITORY = Path(__file__).resolve().parents[1]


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


class Child:
    """A ``fit_child.py`` process importing magalign from ``source``: requests and replies.

    Started at once; :meth:`ready` waits for it to have imported the package.
    """

    def __init__(self, source: Path, cpu: int) -> None:
        child = Path(__file__).with_name("fit_child.py")
        self.process = subprocess.Popen(
            [sys.executable, str(child), str(source)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        os.sched_setaffinity(self.process.pid, {cpu})

    def ready(self) -> str:
        """Its magalign's version, once imported."""
        version: str = self.reply()["version"]
        return version

    def ask(self, request: dict[str, Any]) -> dict[str, Any]:
        stdin: IO[str] = self.process.stdin  # type: ignore[assignment]
        stdin.write(json.dumps(request) + "\n")
        stdin.flush()
        return self.reply()

    def reply(self) -> dict[str, Any]:
        stdout: IO[str] = self.process.stdout  # type: ignore[assignment]
        line = stdout.readline()
        if not line:  # its error is on our standard error, which it shares
            sys.exit(f"a child process ended (exit {self.process.wait()})")
        answer: dict[str, Any] = json.loads(line)
        return answer

    def close(self) -> None:
        if self.process.stdin is not None:
            self.process.stdin.close()
        self.process.wait()


def git(*arguments: str) -> str:
    return subprocess.run(
        ["git", "-C", str(REPOSITORY), *arguments], check=True, capture_output=True, text=True
    ).stdout.strip()


def extract_source(revision: str, into: Path) -> Path:
    """``src`` of ``revision`` written under ``into`` (from ``git archive``); its path."""
    archive = subprocess.Popen(
        ["git", "-C", str(REPOSITORY), "archive", "--format=tar", revision, "src"],
        stdout=subprocess.PIPE,
    )
    with tarfile.open(fileobj=archive.stdout, mode="r|") as tar:
        tar.extractall(into, filter="data")
    if archive.wait() != 0:
        sys.exit(f"git archive {revision} src failed")
    return into / "src"


def against(revision: str, max_exponent: int, repeats: int) -> None:
    """Time ``fit_alignment`` of ``revision`` and of the working tree, interleaved."""
    old_commit = git("rev-parse", "--short", f"{revision}^{{commit}}")
    new_commit = git("rev-parse", "--short", "HEAD")
    edited = " with uncommitted changes to src" if git("status", "--porcelain", "src") else ""
    rng = np.random.default_rng(20261214)  # the arrays of the default run
    # Every child on the one processor this process may use first: the two versions never run
    # at once, and neither gets a faster or a quieter processor than the other.
    cpu = min(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory(prefix="magalign-bench-fit-") as folder:
        work = Path(folder)
        sources = {"old": extract_source(old_commit, work), "new": REPOSITORY / "src"}
        paths = [str(work / "reference.npy"), str(work / "sensor.npy")]
        versions: dict[str, str] = {}
        ratios: list[tuple[str, float]] = []
        for exponent in range(4, max_exponent + 1):
            reference, sensor = recording(10**exponent, rng)
            np.save(paths[0], reference)
            np.save(paths[1], sensor)
            del reference, sensor
            best = {case: {"old": float("inf"), "new": float("inf")} for case in CASES}
            pairs: dict[tuple[str, str], list[float]] = {case: [] for case in CASES}
            matrices: dict[tuple[str, str], dict[str, Any]] = {}
            for repeat in range(repeats):
                # A new pair of processes every round: how fast one process fits (where its
                # buffers lie, how its memory is mapped) differs by up to 15 % from one process
                # to the next for the same code, and stays so while it lives.
                children = {name: Child(source, cpu) for name, source in sources.items()}
                try:
                    for name, child in children.items():
                        versions[name] = child.ready()
                        child.ask({"load": paths, "warm": CASES})
                    # Old first, then new first: neither always follows the other's fit.
                    order = ("old", "new") if repeat % 2 == 0 else ("new", "old")
                    for case in CASES:
                        answers = {name: children[name].ask({"fit": case}) for name in order}
                        for name, answer in answers.items():
                            best[case][name] = min(best[case][name], answer["seconds"])
                        pairs[case].append(answers["new"]["seconds"] / answers["old"]["seconds"])
                        matrices[case] = {
                            name: answer["matrix"] for name, answer in answers.items()
                        }
                finally:
                    for child in children.values():
                        child.close()
            if exponent == 4:
                print(
                    f"old: magalign {versions['old']} at {old_commit}; new: magalign "
                    f"{versions['new']}, the working tree at {new_commit}{edited}; best of "
                    f"{repeats} rounds, each a new pair of processes; median and range: of "
                    "new/old within each round"
                )
                header = (
                    f"{'N':>10} {'model/method':<19} {'old ms':>9} {'new ms':>9} "
                    f"{'new/old':>9} {'median':>7} {'range':>11} {'max|dH|':>9}"
                )
                print(header)
                print("-" * len(header))
            ratios = []
            for case in CASES:
                model, method = case
                ratio = best[case]["new"] / best[case]["old"]
                ratios.append((f"{model}/{method}", ratio))
                difference = np.abs(np.subtract(matrices[case]["new"], matrices[case]["old"]))
                print(
                    f"{10**exponent:>10} {model + '/' + method:<19} "
                    f"{best[case]['old'] * 1e3:9.1f} {best[case]['new'] * 1e3:9.1f} "
                    f"{ratio:9.3f} {float(np.median(pairs[case])):7.3f} "
                    f"{min(pairs[case]):5.2f}-{max(pairs[case]):<5.2f} "
                    f"{difference.max():9.1e}",
                    flush=True,
                )
    print()
    met = all(ratio <= TARGET_AGAINST_RATIO for _, ratio in ratios)
    each = ", ".join(
        f"{case} {ratio:.3f}" + ("" if ratio <= TARGET_AGAINST_RATIO else " (over)")
        for case, ratio in ratios
    )
    print(
        f"N=1e{max_exponent}: new ÷ old within {TARGET_AGAINST_RATIO} for every case: "
        f"{'met' if met else 'NOT met'} ({each})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-exponent", type=int, default=7, help="largest N is 10**this")
    parser.add_argument(
        "--repeats",
        type=int,
        help="timing repeats (best is kept; default 3, or 9 with --against)",
    )
    parser.add_argument(
        "--against",
        metavar="REV",
        help="time the code of this git revision against the working tree's instead",
    )
    arguments = parser.parse_args()
    if arguments.against is not None:
        if arguments.max_exponent < 4:
            parser.error("--max-exponent must be at least 4")
        against(arguments.against, arguments.max_exponent, arguments.repeats or 9)
        return
    arguments.repeats = arguments.repeats or 3
    rng = np.random.default_rng(20261214)
    warnings.simplefilter("ignore", ma.CalibrationWarning)

    kernels = _kernels.compiled(10**9) is not None  # numba imported here, before any timing
    print(
        f"{_kernels.KERNELS_VARIABLE}={_kernels.kernel_setting()}: "
        + (
            f"compiled kernels above {_kernels.KERNEL_MIN_ROWS:,} rows per chunk"
            if kernels
            else "numpy only"
        )
        + " (benchmarks/bench_cores.py compares the two)"
    )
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
