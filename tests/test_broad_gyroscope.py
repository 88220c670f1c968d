"""The magnetometer-to-gyroscope rotation and delay from rates alone, on the BROAD trials.

Data: the BROAD dataset, D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD—A Benchmark for
Robust Inertial Orientation Estimation", Data 6(7), 2021, CC BY 4.0 (tests/broad.py).

``fit_to_gyroscope`` needs neither the optical attitude nor the field, and the magnetometer and
gyroscope streams have no gap: each trial is fitted whole (about 53,000 rows at 285.714 Hz,
three minutes). Parameters: the rotation, the magnetometer's offset, the gyroscope's bias and
the delay; the covariance is the jackknife over 32 ramped batches.

Why a cutoff of 5 Hz. The magnetometer samples at about 100 Hz inside the 285.7 Hz stream, its
rows held or interpolated (a pattern at 14.3 Hz and above), and its noise is about 690 nT per
axis (the standard deviation at rest in trial 05). The hand's turning lies below about 3 Hz.
The delay moves with the cutoff while the angles do not: on 02, 05, 07, 09 the delays are
-12.10 ± 0.35, -10.53 ± 0.36, -11.17 ± 0.12, -11.60 ± 0.10 ms at 8 Hz (pairwise z RMS 2.5:
the slow and the fast trials disagree beyond their errors), -11.78 ± 0.45, -10.39 ± 0.58,
-11.35 ± 0.20, -11.71 ± 0.13 ms at 5 Hz (RMS 1.5), RMS 1.2 at 3 Hz: the magnetometer's
delay is not quite one constant over frequency (its own filter and the 100 Hz resampling),
which a fit that leans on 5-8 Hz, where only the fast trials have motion, sees as a delay that
depends on the motion. At 5 Hz the constant-delay model holds within the errors.

Measured at 5 Hz (recorded in the report of this work): angles (alpha, beta, gamma) of
(-0.41, -0.16, -0.13) ± (0.07, 0.09, 0.17)°, (-0.47, -0.05, 0.10) ± (0.19, 0.15, 0.22)°,
(-0.19, -0.16, -0.30) ± (0.34, 0.25, 0.09)° and (-0.52, -0.19, -0.17) ± (0.30, 0.15, 0.14)° on
02, 05, 07 and 09, pairwise z RMS 0.70; the magnetometer lags the gyroscope by 10.4 to 11.8
ms (about 3.2 samples). The chain closes: with the gyroscope's -4.15 ms behind the optical
clock (tests/test_broad_optical_gyro.py) it predicts -15.9, -14.6, -15.5 and -15.9 ms for the
magnetometer behind the optical clock, which ``fit_delay`` against the optical reference field
measures as -15.59 ± 0.25, -15.55 ± 0.51, -15.41 ± 0.13 and -15.76 ± 0.09 ms.

The gyroscope's bias is checked against its mean over the dataset's rows at rest on the slow
trials (02, 05); on the fast ones (07, 09, 6 rad/s RMS) a gyroscope scale off by a percent or
two, which the model leaves out, moves the fitted bias by several of its errors.
"""

from __future__ import annotations

import functools
import itertools
import warnings

import numpy as np
import pytest

from broad import load_trial, requires_broad
from magalign.estimators.gyroscope_reference import fit_to_gyroscope

pytestmark = requires_broad

SAME_CALIBRATION = ("02", "05", "07", "09")
SLOW = ("02", "05")
# The criteria: pairwise z-scores with an RMS of at most 2 (about 1 for honest errors).
PAIRWISE_Z_RMS_MAX = 2.0
CUTOFF_HZ = 5.0
MAX_DELAY_SAMPLES = 10.0
# Each error informative: the angles under half a degree, the delay under one sample.
STDERR_MAX_DEG = 0.5
# The magnetometer lags: a negative delay, of some milliseconds (module notes).
LAG_RANGE_S = (-0.016, -0.006)


@functools.cache
def fitted(number: str):
    trial = load_trial(number)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fit_to_gyroscope(
            trial.magnetometer,
            trial.gyroscope,
            rate_hz=trial.rate_hz,
            cutoff_hz=CUTOFF_HZ,
            max_delay_samples=MAX_DELAY_SAMPLES,
        )


def pairwise_z(index: int) -> list[float]:
    z = []
    for a, b in itertools.combinations(SAME_CALIBRATION, 2):
        first, second = fitted(a), fitted(b)
        difference = first.parameters[index] - second.parameters[index]
        z.append(float(difference / np.hypot(first.stderr[index], second.stderr[index])))
    return z


@pytest.mark.parametrize("number", SAME_CALIBRATION)
def test_every_trial_converges_with_informative_errors(number):
    fit = fitted(number)
    assert fit.converged
    assert fit.covariance_kind.startswith("jackknife")
    assert np.all(np.degrees(fit.stderr[:3]) < STDERR_MAX_DEG), np.degrees(fit.stderr[:3])
    assert fit.delay_stderr_seconds < 1.0 / load_trial(number).rate_hz
    assert LAG_RANGE_S[0] < fit.delay_seconds < LAG_RANGE_S[1], fit.delay_seconds


def test_rotations_of_one_calibration_agree_within_their_errors():
    z = [value for index in range(3) for value in pairwise_z(index)]
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert rms <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)


def test_delays_of_one_calibration_agree_within_their_errors():
    index = fitted(SAME_CALIBRATION[0]).parameter_names.index("delay")
    z = pairwise_z(index)
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert rms <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)


def test_the_bias_of_the_slow_trials_is_the_gyroscope_at_rest():
    z = []
    for number in SLOW:
        trial = load_trial(number)
        fit = fitted(number)
        at_rest = trial.gyroscope[~trial.movement].mean(axis=0)
        z.extend((fit.gyro_bias - at_rest) / np.sqrt(np.diag(fit.gyro_bias_covariance)))
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert rms <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)
