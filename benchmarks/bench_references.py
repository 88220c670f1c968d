"""The cost of aligning a magnetometer to an attitude or a gyroscope, against the plain fit.

For a simulated IMU tumbling at 100 Hz (``ma.simulate_imu``), every line gives, measured side
by side in one run: the time of one fit, its time per row, and its ratio to
``ma.fit_alignment`` of the same rows against the field seen through the attitude (the
one-pass fit of two magnetometers, the floor). Each time is the best of ``--repeats`` runs.

- ``attitude, given field``: ``fit_to_attitude(field=(E, N, U))``, Wahba's rotation with the
  rows' sandwich or jackknife;
- ``attitude, fitted field``: ``field="fit"``, Gauss-Newton over the rows;
- ``attitude, fitted field and delay``: ``rate_hz=`` too;
- ``gyroscope``: ``fit_to_gyroscope`` with bias, offset and delay.

Run: ``.venv/bin/python benchmarks/bench_references.py [--rows 100000] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable

import magalign as ma
from magalign.attitude import field_in_body


def best(function: Callable[[], object], repeats: int) -> float:
    """The shortest of ``repeats`` timings of ``function()``, seconds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=3)
    arguments = parser.parse_args()
    rows, repeats = arguments.rows, arguments.repeats
    imu = ma.simulate_imu(rows, delay=-0.008, gyro_bias=(0.01, -0.005, 0.002), rng=0)
    body = field_in_body(imu.attitude, imu.truth.field)
    fits: dict[str, Callable[[], object]] = {
        "fit_alignment (floor)": lambda: ma.fit_alignment(body, imu.magnetometer, model="rotation"),
        "attitude, given field": lambda: ma.fit_to_attitude(
            imu.magnetometer, imu.attitude, field=imu.truth.field
        ),
        "attitude, fitted field": lambda: ma.fit_to_attitude(
            imu.magnetometer, imu.attitude, field="fit"
        ),
        "attitude, fitted field and delay": lambda: ma.fit_to_attitude(
            imu.magnetometer, imu.attitude, field="fit", rate_hz=imu.rate_hz
        ),
        "gyroscope (bias, offset, delay)": lambda: ma.fit_to_gyroscope(
            imu.magnetometer, imu.gyroscope, rate_hz=imu.rate_hz
        ),
    }
    print(f"{rows} rows at {imu.rate_hz:g} Hz, best of {repeats}")
    floor = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, fit in fits.items():
            seconds = best(fit, repeats)
            floor = seconds if floor is None else floor
            print(
                f"  {name:34s} {seconds * 1e3:9.1f} ms  {seconds / rows * 1e6:7.2f} µs/row  "
                f"{seconds / floor:7.1f}× the floor"
            )


if __name__ == "__main__":
    main()
