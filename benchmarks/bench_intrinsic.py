"""Intrinsic calibration on a real recording: magalign beside independent implementations.

The recording is ``shared/data/qmc5883l_raw_calibration_filtered.csv`` (a QMC5883L tumbled by
hand, raw counts; the first 3000 samples, a stationary warm-up, are skipped). The figure of
merit is the relative spread of the calibrated magnitude, ``std(|c|) / mean(|c|)``, computed
here in the same way for every method from the calibrated readings it returns.

Measured side by side in one run:

- magalign's ``fit_intrinsic`` with the sphere, diagonal and ellipsoid models (field unknown:
  unit magnitude);
- a plain algebraic ellipsoid fit written here, in the style of MATLAB's ``magcal`` and of
  Freescale's AN4246: the quadric of least algebraic residual for a coefficient vector of unit
  length (the smallest eigenvector of the scatter of the design vector), with no refinement and
  no ellipsoid constraint;
- navlib (MBARI CoMPAS Lab, from PyPI), in a separate virtual environment created here if
  missing (``python -m venv``, ``pip install navlib==2.0.0``) and run in a subprocess on the
  same data (a temporary ``.npy`` file in, calibrated readings as ``.npy`` files and times as
  JSON out): ``cal_mag_ellipsoid_fit_fang`` (Fang et al. 2011), ``cal_mag_twostep_hsi``
  (Alonso and Shuster's TWOSTEP, hard and soft iron; reference field of unit magnitude),
  ``cal_mag_ellipsoid_fit`` (a port of the MATLAB File Exchange ``ellipsoid_fit``) and
  ``cal_mag_sphere_fit``, each as its documentation says, with its own calibrated output.

Times are the best of several repeats of the fit alone (for navlib, timed inside its process,
without its start-up and imports). The target: magalign's ellipsoid no worse than the best
competitor.

Run: ``python benchmarks/bench_intrinsic.py [--venv DIR] [--repeats 5] [--data CSV]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

import magalign as ma

DATA = (
    Path(__file__).resolve().parents[2]
    / "shared"
    / "data"
    / "qmc5883l_raw_calibration_filtered.csv"
)
WARM_UP = 3000  # samples: the recording's first 60 s at 50 Hz
COMPETITOR = "navlib==2.0.0"
DEFAULT_VENV = Path(tempfile.gettempdir()) / "magalign-bench-venv"

# Run by the competitor's interpreter: argv = data.npy, output folder, repeats.
CHILD = r"""
import json, sys, time, warnings
from importlib.metadata import version
from pathlib import Path

import numpy as np

warnings.simplefilter("ignore")  # navlib warns at import that jax and gtsam are missing
from navlib.cal import (
    cal_mag_ellipsoid_fit,
    cal_mag_ellipsoid_fit_fang,
    cal_mag_sphere_fit,
    cal_mag_twostep_hsi,
)

readings = np.load(sys.argv[1])
out = Path(sys.argv[2])
repeats = int(sys.argv[3])
methods = {
    "cal_mag_ellipsoid_fit_fang": lambda: cal_mag_ellipsoid_fit_fang(readings)[2],
    "cal_mag_twostep_hsi": lambda: cal_mag_twostep_hsi(readings, [1.0, 0.0, 0.0])[2],
    "cal_mag_ellipsoid_fit": lambda: cal_mag_ellipsoid_fit(readings)[2],
    "cal_mag_sphere_fit": lambda: cal_mag_sphere_fit(readings)[1],
}
results = {"version": version("navlib"), "methods": {}}
for name, method in methods.items():
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        calibrated = method()
        best = min(best, time.perf_counter() - start)
    calibrated = np.asarray(calibrated, dtype=np.float64)
    if calibrated.shape[0] == 3 and calibrated.shape[1] != 3:
        calibrated = calibrated.T
    path = out / f"{name}.npy"
    np.save(path, calibrated)
    results["methods"][name] = {"time": best, "calibrated": str(path)}
print(json.dumps(results))
"""


def relative_spread(calibrated: np.ndarray) -> float:
    magnitude = np.linalg.norm(calibrated, axis=1)
    return float(magnitude.std() / magnitude.mean())


def best_time(function: Callable[[], object], repeats: int) -> tuple[float, object]:
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def plain_algebraic_fit(readings: np.ndarray) -> np.ndarray:
    """Calibrated readings of the least-squares quadric (unit coefficient vector), unrefined."""
    centre = readings.mean(axis=0)
    scale = np.abs(readings - centre).max()
    x, y, z = ((readings - centre) / scale).T
    design = np.stack(
        [x * x, y * y, z * z, 2 * y * z, 2 * x * z, 2 * x * y, 2 * x, 2 * y, 2 * z, np.ones_like(x)]
    )
    _, vectors = np.linalg.eigh(design @ design.T)
    a, b, c, f, g, h, p, q, r, d = vectors[:, 0]
    shape = np.array([[a, h, g], [h, b, f], [g, f, c]])
    middle = -np.linalg.solve(shape, [p, q, r])
    shape /= middle @ shape @ middle - d  # (x - m)ᵀ E (x - m) = 1
    values, axes = np.linalg.eigh(shape)
    if np.any(values <= 0):
        raise ValueError("the least-squares quadric is not an ellipsoid")
    matrix = axes @ np.diag(np.sqrt(values)) @ axes.T
    return ((readings - centre) / scale - middle) @ matrix.T


def ensure_venv(venv: Path) -> tuple[Path | None, str]:
    """The competitor's interpreter, creating the environment where needed; or why not."""
    python = venv / ("Scripts/python.exe" if sys.platform == "win32" else "bin/python")
    probe = [str(python), "-c", "import navlib.cal"]
    if python.exists() and subprocess.run(probe, capture_output=True).returncode == 0:
        return python, "found"
    steps = [
        [sys.executable, "-m", "venv", str(venv)],
        [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", COMPETITOR],
    ]
    for step in steps:
        done = subprocess.run(step, capture_output=True, text=True)
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
            return None, f"`{' '.join(step)}` failed: {' / '.join(tail)}"
    if subprocess.run(probe, capture_output=True).returncode != 0:
        return None, f"{COMPETITOR} installed into {venv} but `import navlib.cal` fails"
    return python, "created"


def run_competitor(python: Path, readings: np.ndarray, repeats: int) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        data = Path(folder) / "readings.npy"
        np.save(data, readings)
        done = subprocess.run(
            [str(python), "-c", CHILD, str(data), folder, str(repeats)],
            capture_output=True,
            text=True,
            check=False,
        )
        if done.returncode != 0:
            raise RuntimeError(f"navlib run failed:\n{done.stderr}")
        results = json.loads(done.stdout.strip().splitlines()[-1])
        for entry in results["methods"].values():
            entry["spread"] = relative_spread(np.load(entry["calibrated"]))
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--venv", type=Path, default=DEFAULT_VENV)
    parser.add_argument("--repeats", type=int, default=5)
    options = parser.parse_args()
    if not options.data.exists():
        sys.exit(f"The recording {options.data} is not there.")
    counts = np.loadtxt(options.data, delimiter=",", skiprows=3)
    warm_up, readings = counts[:WARM_UP], counts[WARM_UP:]
    print(f"{options.data.name}: {len(readings)} samples after the {WARM_UP}-sample warm-up")

    rows = []  # (method, implementation, spread, seconds)
    fits = {}
    for model in ("sphere", "diagonal", "ellipsoid"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ma.CalibrationWarning)
            seconds, fit = best_time(
                lambda model=model: ma.fit_intrinsic(readings, model=model, unit="counts"),
                options.repeats,
            )
        fits[model] = fit
        spread = relative_spread(fit.apply(readings))
        rows.append((f"fit_intrinsic {model} ({fit.iterations} it.)", "magalign", spread, seconds))
    seconds, calibrated = best_time(lambda: plain_algebraic_fit(readings), options.repeats)
    rows.append(
        (
            "plain algebraic ellipsoid (magcal-style)",
            "this benchmark",
            relative_spread(calibrated),
            seconds,
        )
    )

    python, how = ensure_venv(options.venv)
    if python is None:
        print(f"navlib not measured: {how}")
    else:
        print(f"navlib environment {options.venv} ({how})")
        results = run_competitor(python, readings, options.repeats)
        for name, entry in results["methods"].items():
            rows.append((name, f"navlib {results['version']}", entry["spread"], entry["time"]))

    sigma = np.diff(warm_up, axis=0).std(axis=0) / np.sqrt(2.0)
    ellipsoid = fits["ellipsoid"]
    c = ellipsoid.apply(readings)
    u = c / np.linalg.norm(c, axis=1, keepdims=True)
    radial = np.einsum(
        "ij,jk,ik->i", u, ellipsoid.matrix @ np.diag(sigma**2) @ ellipsoid.matrix.T, u
    )
    floor = np.sqrt(radial.mean()) / np.linalg.norm(c, axis=1).mean()
    print(f"raw readings: relative spread of |raw| {relative_spread(readings):.4f}")
    noise = ", ".join(f"{value:.1f}" for value in sigma)
    print(f"noise floor (warm-up noise {noise} counts, through the fitted matrix): {floor:.4f}")
    print()
    reference = rows[2][2]
    print("| method | implementation | relative spread | ÷ magalign ellipsoid | time |")
    print("|---|---|---:|---:|---:|")
    for method, implementation, spread, seconds in rows:
        ratio = spread / reference
        print(
            f"| {method} | {implementation} | {spread:.6f} | {ratio:.4f} | {seconds * 1e3:.1f} ms |"
        )
    competitors = [row for row in rows if row[1] != "magalign"]
    best = min(competitors, key=lambda row: row[2])
    verdict = "met" if reference <= best[2] else "NOT met"
    print()
    print(
        f"Target (magalign ellipsoid no worse than the best competitor): {verdict}; "
        f"{reference:.6f} against {best[2]:.6f} ({best[0]}, {best[1]})."
    )


if __name__ == "__main__":
    main()
