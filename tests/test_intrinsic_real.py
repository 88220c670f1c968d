"""fit_intrinsic on a real recording: a QMC5883L MEMS magnetometer tumbled by hand.

The recording (``shared/data/qmc5883l_raw_calibration_filtered.csv``, see its SOURCES.md) holds
raw counts at 50 Hz: a 60 s, mostly stationary warm-up (3000 samples), then 19,745 samples of
tumbling through the whole sphere. The field's magnitude and the count's scale are unknown, so
the fit calibrates to unit magnitude. Skipped where the data folder is absent (a clone outside
this workplace).

The threshold is derived from the data. The warm-up shows the sensor's own noise: the RMS of
successive differences over sqrt(2) is about 21 counts on each axis (the differences remove the
warm-up's slow drift), and the moving part's second differences give the same. Carried through
the fitted matrix, that noise alone spreads the calibrated magnitude by NOISE_FLOOR ≈ 2.2%: no
calibration can do better. What is left above it is the part of the recording that no
ellipsoid describes (at the time of writing the fit leaves 1.31 times the floor). A fit that
left more than FLOOR_FACTOR times the floor would have missed the ellipsoid.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import magalign as ma

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
RECORDING = DATA / "qmc5883l_raw_calibration_filtered.csv"
WARM_UP = 3000  # samples of the stationary start (60 s at 50 Hz)
# The calibrated magnitude's relative spread may exceed what the sensor's noise alone leaves
# by at most this factor (1.31 measured: the rest is what no ellipsoid describes).
FLOOR_FACTOR = 1.5
# ... and must be far below the raw readings' own (9.7%, the hard-iron offset dominating).
RAW_FACTOR = 3.0

pytestmark = pytest.mark.skipif(not RECORDING.exists(), reason=f"{RECORDING} is not there")


@pytest.fixture(scope="module")
def recording() -> tuple[np.ndarray, np.ndarray]:
    counts = np.loadtxt(RECORDING, delimiter=",", skiprows=3)
    return counts[:WARM_UP], counts[WARM_UP:]


@pytest.fixture(scope="module")
def fits(recording) -> dict[str, ma.Intrinsic]:
    _, tumbling = recording
    with warnings.catch_warnings():
        warnings.simplefilter("error", ma.CalibrationWarning)
        return {
            model: ma.fit_intrinsic(tumbling, model=model, unit="counts")
            for model in ("sphere", "diagonal", "ellipsoid")
        }


def relative_spread(vectors: np.ndarray) -> float:
    magnitude = np.linalg.norm(vectors, axis=1)
    return float(magnitude.std() / magnitude.mean())


def noise_floor(warm_up: np.ndarray, fit: ma.Intrinsic, tumbling: np.ndarray) -> float:
    """Relative spread of the calibrated magnitude that the sensor's noise alone makes."""
    sigma = np.diff(warm_up, axis=0).std(axis=0) / np.sqrt(2.0)  # counts, per axis
    calibrated = fit.apply(tumbling)
    u = calibrated / np.linalg.norm(calibrated, axis=1, keepdims=True)
    radial = np.einsum("ij,jk,ik->i", u, fit.matrix @ np.diag(sigma**2) @ fit.matrix.T, u)
    return float(np.sqrt(radial.mean()) / np.linalg.norm(calibrated, axis=1).mean())


def test_ellipsoid_fit_reaches_near_the_noise_floor(recording, fits):
    warm_up, tumbling = recording
    fit = fits["ellipsoid"]
    floor = noise_floor(warm_up, fit, tumbling)
    assert 0.015 < floor < 0.03  # the noise estimate itself is what the docstring says
    assert fit.magnitude_spread == pytest.approx(relative_spread(fit.apply(tumbling)), rel=1e-9)
    assert fit.magnitude_spread < FLOOR_FACTOR * floor
    assert fit.magnitude_spread < relative_spread(tumbling) / RAW_FACTOR
    assert fit.converged
    assert fit.coverage > 0.9
    assert fit.condition_number < 10.0
    assert fit.field is None
    assert np.linalg.norm(fit.apply(tumbling), axis=1).mean() == pytest.approx(1.0, abs=1e-3)
    # The centre of the recording's min/max box, near (6202, 242, 3478) counts.
    np.testing.assert_allclose(fit.offset, [6202.0, 242.0, 3478.0], atol=30.0)


def test_richer_models_fit_better(fits):
    # Nested models: the maximum-likelihood cost can only fall from sphere to ellipsoid.
    sphere, diagonal, ellipsoid = (fits[m] for m in ("sphere", "diagonal", "ellipsoid"))
    assert sphere.residual_rms > diagonal.residual_rms > ellipsoid.residual_rms
    assert sphere.magnitude_spread > 3 * diagonal.magnitude_spread  # axes 778 … 1674 counts
    assert diagonal.magnitude_spread > ellipsoid.magnitude_spread


def test_read_sensors_gives_the_same_fit(recording, fits):
    data = ma.read_sensors(RECORDING, skip_rows=2, unit="counts")
    readings = data.sensors["m"]
    np.testing.assert_array_equal(readings[WARM_UP:], recording[1])
    again = ma.fit_intrinsic(readings[WARM_UP:], unit="counts")
    assert again == fits["ellipsoid"]


def test_warm_up_included_still_calibrates(recording, fits):
    # The stationary start only adds readings at one point: the fit stays close.
    warm_up, tumbling = recording
    fit = ma.fit_intrinsic(np.concatenate([warm_up, tumbling]), unit="counts")
    np.testing.assert_allclose(fit.offset, fits["ellipsoid"].offset, atol=15.0)
    assert fit.magnitude_spread < FLOOR_FACTOR * noise_floor(warm_up, fits["ellipsoid"], tumbling)
