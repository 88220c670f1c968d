"""fit_to_attitude on real recordings: the BROAD trials (Laidig et al. 2021, CC BY 4.0).

One IMU turned by hand under optical motion capture (tests/broad.py): the optical attitude
(IMU to the room's ENU frame) is the reference, the room's field is fitted with the rotation
and the magnetometer's delay, ``fit_to_attitude(..., field="fit", rate_hz=...)``, on each
trial's longest stretch of valid attitudes. The four undisturbed trials recorded under one
calibration of the sensor (02, 05, 07, 09) must agree, within the errors the fit states, on
what belongs to the hardware: the rotation from the magnetometer to the optical frame and the
magnetometer's delay. The residuals (800-1000 nT RMS, twenty times the sensor's noise) are
correlated over hundreds of samples, so the errors are the jackknife's over batches.

Measured (2026-12): rotations of 0.4-0.7° from the optical frame, their errors 0.05-0.2°,
pairwise z RMS 1.67; delays -15.4 to -16.1 ms (0.09-0.58 ms), z RMS 1.18; the fitted field
44,000-44,500 nT dipping 69.1-70.0°, each within 1.6 standard errors of its trial's mean
field's magnitude and 0.7 of its dip with the readings aligned.
"""

from __future__ import annotations

import functools
import itertools
import warnings

import numpy as np
import pytest

from broad import load_trial, requires_broad
from magalign.attitude import rotation_matrices
from magalign.estimators.attitude_reference import fit_to_attitude
from magalign.rotation import euler_to_matrix

pytestmark = requires_broad

SAME_CALIBRATION = ("02", "05", "07", "09")
MAX_DELAY_SAMPLES = 10.0
# As tests/test_broad_alignment.py and tests/test_broad_delay.py: pairwise z-scores with an RMS
# of at most 2 (about 1 for honest errors), each error informative.
PAIRWISE_Z_RMS_MAX = 2.0
STDERR_MAX_DEG = 0.5
STDERR_MAX_SAMPLES = 1.0
# "Roughly 14 ms" (the dataset's notes): the magnetometer lags, a negative delay here.
LAG_RANGE_S = (-0.020, -0.010)
# A single trial's field against its own mean field, in standard errors.
Z_MAX = 3.0


@functools.cache
def fitted(number: str):
    trial = load_trial(number)
    rows = trial.longest_valid_stretch()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_to_attitude(
            trial.magnetometer[rows],
            trial.quaternion[rows],
            field="fit",
            rate_hz=trial.rate_hz,
            max_delay_samples=MAX_DELAY_SAMPLES,
        )
    return fit, tuple(str(warning.message) for warning in caught)


def pairwise_z(values, errors):
    return np.array(
        [
            (values[a] - values[b]) / np.hypot(errors[a], errors[b])
            for a, b in itertools.combinations(SAME_CALIBRATION, 2)
        ]
    )


@pytest.mark.parametrize("number", SAME_CALIBRATION)
def test_the_fit_converges_quietly_with_the_jackknife(number):
    fit, messages = fitted(number)
    assert fit.converged
    # The magnetometer samples at about 100 Hz inside the 285.7 Hz stream (the dataset's
    # notes): the one warning, which names its native rate.
    assert len(messages) == 1, messages
    assert "stream is upsampled" in messages[0]
    native = float(messages[0].split("native rate of about ")[1].split(" Hz")[0])
    assert 95.0 < native < 105.0
    assert fit.covariance_kind.startswith("jackknife")
    assert fit.effective_samples < 0.05 * fit.n_samples
    angles, errors = np.degrees(fit.parameters[:3]), np.degrees(fit.stderr[:3])
    print(
        f"{number}: angles {np.round(angles, 3)} ± {np.round(errors, 3)}°, field "
        f"{fit.magnitude:.0f} ± {fit.magnitude_stderr:.0f} nT, dip {fit.dip_degrees:.3f} ± "
        f"{fit.dip_stderr_degrees:.3f}°, delay {1e3 * fit.delay_seconds:.2f} ± "
        f"{1e3 * fit.delay_stderr_seconds:.2f} ms, residual {np.round(fit.residual_rms)} nT"
    )


def test_the_rotations_of_one_calibration_agree_within_their_errors():
    angles = {n: np.degrees(fitted(n)[0].parameters[:3]) for n in SAME_CALIBRATION}
    errors = {n: np.degrees(fitted(n)[0].stderr[:3]) for n in SAME_CALIBRATION}
    for number in SAME_CALIBRATION:
        assert np.all(errors[number] < STDERR_MAX_DEG), (number, errors[number])
    z = pairwise_z(angles, errors)
    rms = float(np.sqrt(np.mean(np.square(z))))
    print(f"rotations: pairwise z RMS {rms:.2f}, z {np.round(z, 2).tolist()}")
    assert rms <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)


def test_the_delays_of_one_calibration_agree_within_their_errors():
    delays = {n: fitted(n)[0].delay_seconds for n in SAME_CALIBRATION}
    errors = {n: fitted(n)[0].delay_stderr_seconds for n in SAME_CALIBRATION}
    for number in SAME_CALIBRATION:
        fit = fitted(number)[0]
        assert LAG_RANGE_S[0] < delays[number] < LAG_RANGE_S[1]
        assert errors[number] * fit.rate_hz < STDERR_MAX_SAMPLES
        assert fit.alignment.delay_samples == pytest.approx(delays[number] * fit.rate_hz)
    z = pairwise_z(delays, errors)
    rms = float(np.sqrt(np.mean(np.square(z))))
    print(f"delays: pairwise z RMS {rms:.2f}, z {np.round(z, 2).tolist()}")
    assert rms <= PAIRWISE_Z_RMS_MAX, np.round(z, 2)


@pytest.mark.parametrize("number", SAME_CALIBRATION)
def test_the_fitted_field_is_the_trials_mean_field(number):
    # The trial's mean field (tests/broad.py) is the mean of R(q_t) m_t over the valid rows,
    # the magnetometer neither aligned nor shifted by its delay; the fitted field is that mean
    # of the aligned magnetometer at the delay. The magnitude is the same within its error.
    # The direction is not: a turn of the readings turns their mean world vector by as much
    # where the attitudes do not cover every direction evenly (0.1-0.3° of dip here, the
    # misalignment being 0.4-0.7°), and with the readings aligned the dips agree.
    fit, _ = fitted(number)
    trial = load_trial(number)
    room = trial.room_field()
    aligned = np.mean(
        np.einsum(
            "tij,tj->ti",
            rotation_matrices(trial.quaternion[trial.valid]),
            trial.magnetometer[trial.valid] @ fit.alignment.matrix.T,
        ),
        axis=0,
    )
    magnitude = float(np.linalg.norm(room))
    dip, aligned_dip = (
        float(np.degrees(np.arctan2(-v[2], np.hypot(v[0], v[1])))) for v in (room, aligned)
    )
    turn = np.degrees(
        np.arccos(np.clip((np.trace(euler_to_matrix(*fit.parameters[:3])) - 1.0) / 2.0, -1, 1))
    )
    print(
        f"{number}: fitted {fit.magnitude:.0f} ± {fit.magnitude_stderr:.0f} nT dipping "
        f"{fit.dip_degrees:.3f} ± {fit.dip_stderr_degrees:.3f}°; mean field {magnitude:.0f} nT "
        f"dipping {dip:.3f}° ({aligned_dip:.3f}° aligned); misalignment {turn:.2f}°"
    )
    assert abs(fit.magnitude - magnitude) < Z_MAX * fit.magnitude_stderr
    assert abs(fit.dip_degrees - aligned_dip) < Z_MAX * fit.dip_stderr_degrees
    assert abs(fit.dip_degrees - dip) < Z_MAX * fit.dip_stderr_degrees + turn
