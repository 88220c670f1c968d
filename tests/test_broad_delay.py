"""The delay fit on real recordings: the BROAD trials (Laidig et al. 2021, CC BY 4.0).

Each trial's reference is ``R(q)ᵀ m_E`` (tests/broad.py), the magnetometer is the sensor, at the
stream's 285.714 Hz, model "rotation". The delay fit needs rows in time order at a constant
rate, so each trial is fitted on its longest contiguous stretch of rows with a valid optical
attitude (the gaps where the cameras lost the markers are left out, not bridged).

The source reports that the magnetometer lags the optical reference by roughly 14 ms (about 4
samples) and that trials 02, 05, 07 and 09 were recorded under one calibration of the sensor:
their delays must agree within the errors the fit reports.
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

# Searched either side: the delay is about 4 samples, so 10 leaves room on both sides.
MAX_DELAY_SAMPLES = 10.0
SAME_CALIBRATION = ("02", "05", "07", "09")
# The criterion: the pairwise z-scores of trials with one calibration have an RMS of at
# most 2 (for honest errors the z-scores are about N(0, 1), RMS about 1), while each error stays
# under a sample.
PAIRWISE_Z_RMS_MAX = 2.0
STDERR_MAX_SAMPLES = 1.0
# "Roughly 14 ms" (SOURCES.md): the magnetometer's rows lag, a negative delay here.
LAG_RANGE_S = (-0.020, -0.010)
# The magnetometer samples at about 100 Hz inside the 285.7 Hz stream (SOURCES.md).
NATIVE_RATE_HZ = (95.0, 105.0)


@functools.cache
def fitted(number: str) -> tuple[ma.DelayFit, tuple[str, ...]]:
    """The delay fit of a trial's longest valid stretch, and the warnings it gave."""
    trial = load_trial(number)
    rows = trial.longest_valid_stretch()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = ma.fit_delay(
            trial.reference_field()[rows],
            trial.magnetometer[rows],
            rate_hz=trial.rate_hz,
            model="rotation",
            max_delay_samples=MAX_DELAY_SAMPLES,
        )
    return fit, tuple(str(warning.message) for warning in caught)


@pytest.mark.parametrize("number", TRIALS)
def test_the_delay_fit_converges_on_every_trial(number):
    fit, messages = fitted(number)
    assert not [m for m in messages if "did not converge" in m or "search range" in m]
    assert fit.converged
    assert np.isfinite(fit.delay_samples)
    assert np.isfinite(fit.stderr_samples)
    assert fit.stderr_samples > 0.0
    assert abs(fit.delay_samples) < MAX_DELAY_SAMPLES


def test_trials_under_one_calibration_agree_within_their_errors():
    fits = {number: fitted(number)[0] for number in SAME_CALIBRATION}
    for fit in fits.values():
        assert fit.stderr_samples < STDERR_MAX_SAMPLES
        assert fit.stderr_kind.startswith("jackknife")
        assert LAG_RANGE_S[0] < fit.delay_seconds < LAG_RANGE_S[1]
    z = [
        (fits[a].delay_samples - fits[b].delay_samples)
        / np.hypot(fits[a].stderr_samples, fits[b].stderr_samples)
        for a, b in itertools.combinations(SAME_CALIBRATION, 2)
    ]
    assert np.sqrt(np.mean(np.square(z))) <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)


def test_the_upsampled_magnetometer_stream_is_detected():
    fit, messages = fitted("02")
    assert NATIVE_RATE_HZ[0] < fit.native_rate_hz < NATIVE_RATE_HZ[1]
    # Held and interpolated rows (SOURCES.md): both a large part of the stream.
    assert 0.2 < fit.repeated_fraction < 0.4
    assert 0.2 < fit.interpolated_fraction < 0.5
    assert fit.upsampled
    assert any("stream is upsampled" in m for m in messages)
    assert "native rate about" in fit.summary()
