"""Two paths from the magnetometer to the optical frame agree: BROAD trials of one calibration.

Data: the BROAD dataset, D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD—A Benchmark for
Robust Inertial Orientation Estimation", Data 6(7), 2021, CC BY 4.0 (tests/broad.py).

- **Directly**: ``fit_to_attitude`` against the optical attitude, the room's field fitted
  jointly with the rotation and the delay (tests/test_broad_attitude.py).
- **Through the gyroscope**: ``fit_to_gyroscope`` (magnetometer to gyroscope, from the field's
  rate of change and the rates alone: no attitude, no field; tests/test_broad_gyroscope.py),
  then the gyroscope to the optical frame from the optical angular rate
  (tests/test_broad_optical_gyro.py), chained with their errors
  (``magalign.estimators.chain``).

The two use the same magnetometer and optical rows but different models and different errors
(the field's direction against its rate of change), so they are close to independent: their
difference, over the errors of both, is a check of the stated errors that no simulation gives.
Measured: z-scores of the three angles' differences with an RMS of 1.34 over the four trials
(the largest 3.1, beta of 02, whose Mahalanobis distance is 3.7: p = 0.003); the delays chain,
the magnetometer's behind the gyroscope plus the gyroscope's behind the optical clock against
the magnetometer's behind the optical clock, within 0.5-1.8 of their errors.
"""

from __future__ import annotations

import numpy as np

import magalign as ma
import test_broad_attitude as attitude_path
import test_broad_gyroscope as gyroscope_path
import test_broad_optical_gyro as optical_path
from broad import requires_broad
from magalign.estimators.chain import as_rotation_estimate, chain_rotations, rotation_difference

pytestmark = requires_broad

SAME_CALIBRATION = ("02", "05", "07", "09")
# The criterion of every comparison of BROAD trials here: z-scores with an RMS of at most 2.
Z_RMS_MAX = 2.0


def direct(number: str) -> ma.BodyAlignment:
    return attitude_path.fitted(number)[0]


def chained(number: str):
    magnetometer_to_gyroscope = as_rotation_estimate(gyroscope_path.fitted(number))
    gyroscope_to_optical = as_rotation_estimate(optical_path.gyro_to_optical(number)[0])
    return chain_rotations(gyroscope_to_optical, magnetometer_to_gyroscope)


def test_the_rotation_directly_and_through_the_gyroscope_agree_within_their_errors():
    differences = [
        rotation_difference(as_rotation_estimate(direct(number)), chained(number))
        for number in SAME_CALIBRATION
    ]
    z = np.array([difference.z_scores for difference in differences])
    assert np.sqrt(np.mean(np.square(z))) <= Z_RMS_MAX, np.round(z, 2)
    # Neither path is a copy of the other: their errors are of the same order, not one nil.
    for number in SAME_CALIBRATION:
        ratio = chained(number).stderr_degrees / np.rad2deg(direct(number).alignment.stderr)
        assert np.all((ratio > 0.2) & (ratio < 5.0)), (number, ratio)


def test_the_delays_chain_through_the_gyroscope():
    z = []
    for number in SAME_CALIBRATION:
        to_gyroscope = gyroscope_path.fitted(number)
        gyroscope_lag = optical_path.gyro_to_optical(number)[0]
        through = to_gyroscope.delay_seconds + gyroscope_lag.delay_seconds
        error = np.hypot(to_gyroscope.delay_stderr_seconds, gyroscope_lag.stderr_seconds)
        fit = direct(number)
        z.append((fit.delay_seconds - through) / np.hypot(fit.delay_stderr_seconds, error))
        # The magnetometer lags the optical clock by 15-16 ms.
        assert -0.017 < fit.delay_seconds < -0.014, fit.delay_seconds
    assert np.sqrt(np.mean(np.square(z))) <= Z_RMS_MAX, np.round(z, 2)
