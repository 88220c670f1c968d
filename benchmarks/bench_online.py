"""The cost of online estimation (magalign.online) against the batch fit of the same rows.

For a time-ordered recording (``ma.simulate_turning``) the rows are fed to
:class:`~magalign.online.OnlineAlignment` in chunks of 10 to 10,000 rows, and to
:class:`~magalign.online.OnlineIntrinsic` likewise for one sensor's tumble; every line gives,
measured side by side in one run, the time of all the updates ÷ the batch fit's time
(``ma.fit_alignment`` or ``ma.fit_intrinsic`` of the arrays at once), the time per row, and the
time of one ``estimate()`` (what ``magalign fit - --follow`` pays once a second). Each ratio is
the best of ``--repeats`` runs, so that a busy machine inflates it less.

Run: ``.venv/bin/python benchmarks/bench_online.py [--rows 200000] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable

import magalign as ma
from magalign.online import OnlineAlignment, OnlineIntrinsic

CHUNKS = (10, 100, 1_000, 10_000)


def best(function: Callable[[], object], repeats: int) -> float:
    """The shortest of ``repeats`` timings of ``function()``, seconds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def alignment_lines(rows: int, repeats: int) -> list[str]:
    sim = ma.simulate_turning(rows, rate_hz=100.0, noise=1.0, rng=0)
    reference, sensor = sim.reference, sim.sensor
    batch = best(lambda: ma.fit_alignment(reference, sensor, method="lstsq"), repeats)
    lines = [f"alignment, {rows} rows, batch fit {batch * 1e3:.1f} ms"]
    for chunk in CHUNKS:

        def feed(chunk: int = chunk) -> OnlineAlignment:
            online = OnlineAlignment(method="lstsq")
            for start in range(0, rows, chunk):
                online.update(reference[start : start + chunk], sensor[start : start + chunk])
            return online

        feeding = best(feed, repeats)
        estimate = best(feed().estimate, repeats)
        lines.append(
            f"  chunks of {chunk:>6}: updates {feeding / batch:6.1f} × batch "
            f"({feeding / rows * 1e6:.2f} µs per row), estimate {estimate * 1e3:.1f} ms"
        )
    return lines


def intrinsic_lines(rows: int, repeats: int) -> list[str]:
    raw = ma.simulate_array(rows, sensors=2, noise=100.0, rng=1).readings["s2"]
    batch = best(lambda: ma.fit_intrinsic(raw, field=50_000.0), repeats)
    lines = [f"intrinsic, {rows} rows, batch fit {batch * 1e3:.1f} ms"]
    for chunk in CHUNKS[1:]:

        def feed(chunk: int = chunk) -> OnlineIntrinsic:
            online = OnlineIntrinsic(field=50_000.0)
            for start in range(0, rows, chunk):
                online.update(raw[start : start + chunk])
            return online

        feeding = best(feed, repeats)
        estimate = best(feed().estimate, repeats)
        lines.append(
            f"  chunks of {chunk:>6}: updates {feeding / batch:6.1f} × batch "
            f"({feeding / rows * 1e6:.2f} µs per row), estimate {estimate * 1e3:.1f} ms"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=200_000)
    parser.add_argument("--repeats", type=int, default=3)
    arguments = parser.parse_args()
    warnings.simplefilter("ignore")
    for line in alignment_lines(arguments.rows, arguments.repeats):
        print(line)
    for line in intrinsic_lines(arguments.rows // 2, arguments.repeats):
        print(line)


if __name__ == "__main__":
    main()
