"""Alignment fits on real recordings: the BROAD trials (Laidig et al. 2021, CC BY 4.0).

One IMU turned by hand under optical motion capture (tests/broad.py): the reference is
``R(q)ᵀ m_E``, the magnetometer the sensor. The residuals are 1-5 µT, ten times and more the
sensor's noise and strongly correlated in time (a lab field not quite uniform, optical errors),
so these trials test what simulations with white noise cannot:

- the rotation between magnetometer and optical frame, fitted jointly with the delay, agrees
  between the four trials recorded under one calibration of the sensor within the errors the
  fit reports (the independent-residual errors were 20-90 times too small);
- a magnet near the path (29) or fixed to the sensor (33) is a misfit, the slow undisturbed
  trials are not;
- the robust affine fit keeps most of every trial's samples, or says why not.
"""

from __future__ import annotations

import functools
import itertools
import warnings

import numpy as np
import pytest

import magalign as ma
from broad import TRIALS, load_trial, requires_broad

pytestmark = requires_broad

SAME_CALIBRATION = ("02", "05", "07", "09")
# The criteria: pairwise z-scores with an RMS of at most 2 (about 1 for honest errors),
# each error informative (under half a degree).
PAIRWISE_Z_RMS_MAX = 2.0
STDERR_MAX_DEG = 0.5
MAX_DELAY_SAMPLES = 10.0


@functools.cache
def delay_fit(number: str) -> ma.DelayFit:
    trial = load_trial(number)
    rows = trial.longest_valid_stretch()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.CalibrationWarning)
        return ma.fit_delay(
            trial.reference_field()[rows],
            trial.magnetometer[rows],
            rate_hz=trial.rate_hz,
            model="rotation",
            max_delay_samples=MAX_DELAY_SAMPLES,
        )


@functools.cache
def plain_fit(number: str, model: str) -> tuple[ma.Alignment, tuple[type[Warning], ...]]:
    trial = load_trial(number)
    valid = trial.valid
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = ma.fit_alignment(
            trial.reference_field()[valid], trial.magnetometer[valid], model=model
        )
    return fit, tuple(warning.category for warning in caught)


def test_rotations_of_one_calibration_agree_within_their_errors():
    angles = {n: np.degrees(delay_fit(n).alignment.euler) for n in SAME_CALIBRATION}
    errors = {n: np.degrees(delay_fit(n).alignment.stderr) for n in SAME_CALIBRATION}
    for number in SAME_CALIBRATION:
        assert np.all(errors[number] < STDERR_MAX_DEG), (number, errors[number])
        assert delay_fit(number).alignment.covariance_kind.startswith("jackknife")
    z = [
        (angles[a] - angles[b]) / np.hypot(errors[a], errors[b])
        for a, b in itertools.combinations(SAME_CALIBRATION, 2)
    ]
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert rms <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)


@pytest.mark.parametrize("number", TRIALS)
def test_correlated_residuals_are_found_on_every_trial(number):
    fit, _ = plain_fit(number, "rotation")
    assert fit.covariance_kind.startswith("jackknife")
    # Correlated over hundreds of samples: worth a few percent of the rows at most.
    assert fit.effective_samples < 0.1 * fit.n_samples


@pytest.mark.parametrize("number", ["29", "33"])
def test_a_magnet_near_the_sensor_is_a_misfit(number):
    _, categories = plain_fit(number, "rotation")
    assert ma.MisfitWarning in categories


@pytest.mark.parametrize("number", ["02", "05", "07", "09"])
def test_undisturbed_trials_are_no_misfit(number):
    # 07 and 09 turn fast with a 15 ms delay left in: 8-9 % of the field, below the 10 % line;
    # the summary reports the figure. With the delay fitted they fall further.
    fit, categories = plain_fit(number, "rotation")
    assert ma.MisfitWarning not in categories
    assert not any("does not fit" in note for note in delay_fit(number).alignment.warnings)
    assert fit.field_rms == pytest.approx(44_000.0, rel=0.03)


@pytest.mark.parametrize("number", TRIALS)
def test_the_robust_affine_fit_keeps_most_samples_or_says_why(number):
    trial = load_trial(number)
    valid = trial.valid
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        robust = ma.fit_alignment_robust(
            trial.reference_field()[valid],
            trial.magnetometer[valid],
            model="affine",
            method="lstsq",
            loss="tukey",
        )
    kept = float(robust.weights.sum() / valid.sum())
    messages = [str(warning.message) for warning in caught]
    # Tukey's fit used to collapse onto one rest (10-36 % of the samples) in a third of them.
    assert kept > 0.5, (kept, messages)
    if number in ("02", "05"):  # slow, undisturbed: nothing to say
        assert messages == []
        assert robust.result.n_outliers < 0.01 * valid.sum()
