"""The gyroscope's rotation into the optical frame, from the optical angular rate: BROAD trials.

Data: the BROAD dataset, D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD—A Benchmark for
Robust Inertial Orientation Estimation", Data 6(7), 2021, CC BY 4.0 (tests/broad.py).

The optical attitude gives the body's rate in its own frame (``magalign.attitude.body_rates``,
on the longest stretch of valid attitudes, rows in time order); the gyroscope reads the same
rate in its frame, late by a constant delay. ``magalign.fit_delay(optical_rates, gyroscope,
model="rotation")`` fits ``optical ≈ R @ gyroscope(t + delay)``: ``R`` carries the gyroscope's
frame into the optical body frame, and the delay (negative) is the gyroscope's lag behind the
optical clock. Why the delay fit holds on rates:

- its model is linear in the sensor, any vectors: rates are as good as fields;
- the gyroscope's bias is an offset the rotation model has not: it is taken off first, the mean
  rate over the dataset's rows at rest (about 20,000 of them: its error, 0.0017 rad/s of noise
  over that, is 1e-5 rad/s, nothing beside the rates of 0.4 to 4.7 rad/s RMS);
- the sensor's noise must be white and small against its change per sample for the delay's
  error and the resampling's correction: the gyroscope is not upsampled (no repeated or
  interpolated rows, native rate 285 Hz) and its noise share is 0.04, under the 0.2 where
  the fit warns;
- the reference's noise (the optical rate, differenced attitude) is correlated over two
  samples, which the sandwich's four lags cover; the residuals' longer correlation (the rotation
  model leaves 10-17 % of the rate, a gyroscope scale off by up to 2 %) is what the jackknife
  over batches and segments is for.

The errors used are the alignment's own (the jackknife over 32 batches where the residuals are
correlated, else independent), conditional on the delay, plus the delay's share of the joint
covariance (``magalign.estimators.chain.as_rotation_estimate``). A jackknife of the rotation
and the delay jointly, computed here from the residuals, agrees with them to within its own
scatter but for one angle of 02 (1.8 times).

Measured (as recorded in the report of this work): the delay is -1.182 ± 0.012, -1.191 ± 0.014,
-1.191 ± 0.0019 and -1.187 ± 0.0034 samples (about -4.16 ms) on 02, 05, 07, 09; the angles are
under 0.2°, with errors of 0.006 to 0.05°; the pairwise z-scores' RMS is 1.93 between trials and
1.5 between the halves of each trial. The turn about z differs between the slow trials (02, 05:
0.16-0.19°) and the fast ones (07, 09: 0.09-0.10°) by 2-3 of their errors, which neither the
jackknife within a trial nor the polar part of a linear fit (the gyroscope's scale and
cross-axis terms left out) removes: an effect that depends on the motion, the main reason the
RMS is nearer 2 than 1.
"""

from __future__ import annotations

import functools
import itertools
import warnings

import numpy as np
import pytest

import magalign as ma
from broad import load_trial, requires_broad
from magalign.attitude import body_rates
from magalign.estimators.chain import RotationEstimate, as_rotation_estimate, rotation_difference
from magalign.resample import spline
from magalign.rotation import GENERATORS, turn_to_euler

pytestmark = requires_broad

SAME_CALIBRATION = ("02", "05", "07", "09")
MAX_DELAY_SAMPLES = 10.0
# The criterion: pairwise z-scores of one calibration's trials have an RMS of at most 2.
PAIRWISE_Z_RMS_MAX = 2.0
# The errors must be informative: a tenth of a degree for the angles, a tenth of a sample for
# the delay (measured: at most 0.05° and 0.014 samples).
STDERR_MAX_DEG = 0.1
DELAY_STDERR_MAX_SAMPLES = 0.1
# The fit warns above a noise share of 0.2 (magalign.estimators.delay).
NOISE_SHARE_MAX = 0.2
# The gyroscope is read once a row: repeated or interpolated rows would make its noise not white.
NEW_ROWS_MIN = 0.99


def rates(number: str, rows: slice | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Optical body rate and bias-free gyroscope rate on a trial's longest valid stretch."""
    trial = load_trial(number)
    stretch = trial.longest_valid_stretch()
    times = np.arange(trial.quaternion.shape[0]) / trial.rate_hz
    optical = body_rates(trial.quaternion[stretch], times[stretch])
    gyroscope = trial.gyroscope[stretch]
    at_rest = ~trial.movement[stretch]
    bias = gyroscope[at_rest].mean(axis=0)
    if rows is None:
        rows = slice(None)
    return optical[rows], (gyroscope - bias)[rows], trial.rate_hz


@functools.cache
def gyro_to_optical(number: str, half: int | None = None) -> tuple[ma.DelayFit, tuple[str, ...]]:
    """The delay fit of the optical rate against the gyroscope (or of one half of the stretch)."""
    optical, gyroscope, rate = rates(number)
    if half is not None:
        middle = optical.shape[0] // 2
        part = slice(0, middle) if half == 0 else slice(middle, None)
        optical, gyroscope = optical[part], gyroscope[part]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = ma.fit_delay(
            optical,
            gyroscope,
            rate_hz=rate,
            model="rotation",
            unit="counts",
            max_delay_samples=MAX_DELAY_SAMPLES,
        )
    return fit, tuple(str(warning.message) for warning in caught)


def estimate(number: str, half: int | None = None) -> RotationEstimate:
    return as_rotation_estimate(gyro_to_optical(number, half)[0])


def joint_jackknife(number: str, batches: int = 32) -> tuple[np.ndarray, float]:
    """The delete-one-batch jackknife of the rotation's Euler angles and the delay, jointly.

    At the fitted rotation H and delay τ, the residual ``r_i - exp([δθ]×) H y(i - τ - δτ)`` is
    ``e_i + [u_i]× δθ + H y'(i - τ) δτ`` (``u_i = H y(i - τ)``, y the spline through the
    gyroscope's rows); each batch's information and score give the estimate without it in one
    Newton step (magalign.estimators.long_run). Independent of the fit's own choice of
    covariance, and holding the delay's coupling to the rotation: an outside check of the
    stated errors. Returns the Euler angles' covariance (rad²) and the delay's variance
    (samples²).
    """
    fit = gyro_to_optical(number)[0]
    optical, gyroscope, _ = rates(number)
    margin = int(MAX_DELAY_SAMPLES) + 2
    rows = np.arange(margin, optical.shape[0] - margin)
    curve = spline(np.arange(optical.shape[0], dtype=float), gyroscope)
    matrix = fit.alignment.matrix
    seen = curve(rows - fit.delay_samples) @ matrix.T
    jacobian = np.concatenate(
        [
            np.einsum("tk,kij->tij", seen, GENERATORS),
            (curve(rows - fit.delay_samples, 1) @ matrix.T)[:, :, None],
        ],
        axis=2,
    )
    residuals = optical[rows] - seen
    size = rows.size // batches
    shape = (batches, size, 3)
    blocks = jacobian[: batches * size].reshape(*shape, 4)
    information = np.einsum("btai,btaj->bij", blocks, blocks)
    scores = np.einsum("btai,bta->bi", blocks, residuals[: batches * size].reshape(shape))
    full = -np.linalg.solve(information.sum(axis=0), scores.sum(axis=0))
    deltas = np.array(
        [
            -np.linalg.solve(
                information.sum(axis=0) - information[b], scores.sum(axis=0) - scores[b]
            )
            for b in range(batches)
        ]
    )
    deltas -= full
    centred = deltas - deltas.mean(axis=0)
    covariance = (batches - 1) / batches * centred.T @ centred
    to_euler = turn_to_euler(fit.alignment.euler)
    assert to_euler is not None
    return to_euler @ covariance[:3, :3] @ to_euler.T, float(covariance[3, 3])


def pairwise_z(estimates: list[RotationEstimate]) -> np.ndarray:
    return np.array(
        [rotation_difference(a, b).z_scores for a, b in itertools.combinations(estimates, 2)]
    )


@pytest.mark.parametrize("number", SAME_CALIBRATION)
def test_the_delay_fits_assumptions_hold_on_rates(number):
    fit, messages = gyro_to_optical(number)
    assert fit.converged
    assert not [m for m in messages if "did not converge" in m or "search range" in m]
    assert fit.noise_share < NOISE_SHARE_MAX
    assert fit.repeated_fraction + fit.interpolated_fraction < 1.0 - NEW_ROWS_MIN
    assert not fit.upsampled
    # The bias taken off: the gyroscope at rest reads zero rate on average.
    _, gyroscope, _ = rates(number)
    at_rest = ~load_trial(number).movement[load_trial(number).longest_valid_stretch()]
    np.testing.assert_allclose(gyroscope[at_rest].mean(axis=0), 0.0, atol=1e-12)


def test_the_delay_is_stated_with_an_error_the_trials_confirm():
    fits = [gyro_to_optical(number)[0] for number in SAME_CALIBRATION]
    for fit in fits:
        assert fit.stderr_samples < DELAY_STDERR_MAX_SAMPLES
        # The gyroscope lags the optical clock by about 4 ms (a bit over a sample).
        assert -0.006 < fit.delay_seconds < -0.003, fit.summary()
    z = [
        (a.delay_samples - b.delay_samples) / np.hypot(a.stderr_samples, b.stderr_samples)
        for a, b in itertools.combinations(fits, 2)
    ]
    assert np.sqrt(np.mean(np.square(z))) <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)


def test_rotations_of_one_calibration_agree_within_their_errors():
    estimates = [estimate(number) for number in SAME_CALIBRATION]
    for number, value in zip(SAME_CALIBRATION, estimates, strict=True):
        assert np.all(value.stderr_degrees < STDERR_MAX_DEG), (number, value)
        # The optical body frame is the IMU's to a fraction of a degree (the dataset aligns it).
        assert np.all(np.abs(value.euler_degrees) < 1.0), (number, value)
    z = pairwise_z(estimates)
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert rms <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)


@pytest.mark.parametrize("number", SAME_CALIBRATION)
def test_the_stated_errors_match_a_joint_jackknife(number):
    # The jackknife of 32 batches has about 31 degrees of freedom: its standard errors scatter
    # by about 13 %; measured, they are 0.79 to 1.81 times the stated ones (the largest ratio
    # 02's beta, 0.0147° against 0.0081°), the delay's 0.64 to 1.13 times. Their pairwise
    # z-scores' RMS is 1.85, against 1.93 with the stated errors.
    angles, delay = joint_jackknife(number)
    stated = estimate(number).stderr_degrees
    ratio = np.degrees(np.sqrt(np.diag(angles))) / stated
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    fit = gyro_to_optical(number)[0]
    assert 0.5 < np.sqrt(delay) / fit.stderr_samples < 2.0


def test_the_halves_of_each_trial_agree_within_their_errors():
    # Repeated recordings under the same conditions: each trial's first and second half.
    z = np.concatenate(
        [pairwise_z([estimate(number, 0), estimate(number, 1)]) for number in SAME_CALIBRATION]
    )
    assert float(np.sqrt(np.mean(np.square(z)))) <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)
    delays = [(gyro_to_optical(n, 0)[0], gyro_to_optical(n, 1)[0]) for n in SAME_CALIBRATION]
    delay_z = [
        (a.delay_samples - b.delay_samples) / np.hypot(a.stderr_samples, b.stderr_samples)
        for a, b in delays
    ]
    assert float(np.sqrt(np.mean(np.square(delay_z)))) <= PAIRWISE_Z_RMS_MAX, delay_z


def test_the_numbers_as_measured(capsys):
    lines = []
    for number in SAME_CALIBRATION:
        fit = gyro_to_optical(number)[0]
        value = estimate(number)
        angles = ", ".join(
            f"{a:+.4f} ± {e:.4f}"
            for a, e in zip(value.euler_degrees, value.stderr_degrees, strict=True)
        )
        lines.append(
            f"{number}: gyroscope to optical ({angles})°, {fit.alignment.covariance_kind}; "
            f"{fit.summary()}"
        )
    z = pairwise_z([estimate(number) for number in SAME_CALIBRATION])
    lines.append(f"pairwise z RMS {np.sqrt(np.mean(np.square(z))):.3f}: {np.round(z, 2).tolist()}")
    with capsys.disabled():
        print("\n" + "\n".join(lines))
    assert len(lines) == len(SAME_CALIBRATION) + 1
