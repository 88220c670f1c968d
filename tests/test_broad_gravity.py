"""The field's dip at the accelerometer's rests on real recordings: the BROAD trials.

Data: the BROAD dataset, D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD—A Benchmark for
Robust Inertial Orientation Estimation", Data 6(7), 2021, CC BY 4.0 (tests/broad.py). The
accelerometer (``imu_acc``, m/s²) is read here from the trial's file.

What the trials show (measured):

- Trials 05 and 09 ("with breaks") have five rests each, 02 three (one of them 0.4 s inside the
  motion); the other trials rest only at their start and end, two rests, and ``check_dip``
  refuses them. Every rest lies flat on the same table at nearly the same heading: the up
  directions are within 1° of each other, and so are the field's directions. The check of
  BROAD is therefore one of the field's constancy (a disturbance), not of the magnetometer's
  alignment to the accelerometer, which rests in one orientation cannot show.
- Undisturbed, the dip's spread is 0.011° (05) and 0.052° (09), against an error of about
  0.03° a rest from the noise within the rests: the spread is noise (χ² p = 0.89 and 0.019).
  The bound asserted, 0.1°, is three times that noise.
- The attached magnet (33) moves the dip of its middle rest (a short pause inside the motion,
  at another heading, the field's direction 26° from the others') from 68.8° to 43.7°, 63 of
  its errors: the verdict names that rest.
- On the two rests of every trial (start and end, by the dataset's flag of rows in motion), the
  dip differs by at most 0.053° on the undisturbed trials, but by 0.85° where a magnet stands
  near the path (29) and 0.46° where one is fixed to the sensor (33).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.io

from broad import load_trial, requires_broad, trial_path
from magalign.errors import DegenerateDataError
from magalign.estimators.gravity import DipCheck, check_dip, dip_angles

pytestmark = requires_broad

WITH_BREAKS = ("05", "09")
UNDISTURBED = ("02", "05", "07", "09", "16", "21")
# Three times the noise of a rest's dip (about 0.03°, measured by check_dip's batch means).
SPREAD_MAX_DEG = 0.1
# A magnet moves the dip of a rest by far more: 0.46° and 0.85° as measured.
DISTURBED_MIN_DEG = 0.3


@functools.cache
def accelerometer(number: str) -> np.ndarray:
    """The trial's accelerometer, m/s², (N, 3)."""
    values = np.ascontiguousarray(scipy.io.loadmat(trial_path(number))["imu_acc"], dtype=float)
    values.setflags(write=False)
    return values


@functools.cache
def checked(number: str) -> DipCheck:
    trial = load_trial(number)
    return check_dip(
        trial.magnetometer,
        accelerometer(number),
        rate_hz=trial.rate_hz,
        gyroscope=trial.gyroscope,
    )


def flagged_rests(number: str) -> list[tuple[int, int]]:
    """Runs of at least 2 s that the dataset flags as not moving, less 50 rows at either end."""
    trial = load_trial(number)
    edges = np.flatnonzero(np.diff(np.concatenate([[1], trial.movement.astype(int), [1]])))
    return [
        (int(a) + 50, int(b) - 50)
        for a, b in zip(edges[0::2], edges[1::2], strict=True)
        if b - a > 2.0 * trial.rate_hz
    ]


@pytest.mark.parametrize("number", WITH_BREAKS)
def test_undisturbed_rests_agree_within_their_noise(number, capsys):
    check = checked(number)
    with capsys.disabled():
        print(
            f"\n{number}: dips {np.round(check.dip_degrees, 3).tolist()} ± "
            f"{np.round(check.stderr_degrees, 3).tolist()}°; {check.summary()}"
        )
    assert check.rests == 5
    assert check.spread_degrees < SPREAD_MAX_DEG
    assert check.explained_by_noise
    # IGRF: 67.9° in Berlin (52.51° N, 13.32° E, 2020); the lab's field dips a degree more.
    assert 67.5 < check.mean_degrees < 70.0
    # All the rests flat on one table: orientations that cannot show a misalignment.
    assert check.up_span_degrees < 2.0
    assert "too close to show a misalignment" in check.summary()
    assert check.gravity == pytest.approx(9.82, abs=0.05)


def test_a_trial_that_rests_only_at_its_ends_is_refused():
    with pytest.raises(DegenerateDataError, match="found 2 rest") as caught:
        checked("07")
    assert "hold the sensor still in several orientations" in str(caught.value)


def test_the_attached_magnet_moves_the_dip_of_one_rest():
    check = checked("33")
    assert check.rests == 3
    assert not check.explained_by_noise
    assert check.spread_degrees > 10 * SPREAD_MAX_DEG
    assert check.disturbed_rest == 1
    assert "disturbance" in check.summary()


@pytest.mark.parametrize("number", [*UNDISTURBED, "29", "33"])
def test_the_first_and_last_rest_agree_unless_disturbed(number):
    trial = load_trial(number)
    rests = flagged_rests(number)
    assert len(rests) >= 2
    dips = [
        float(dip_angles(trial.magnetometer[a:b].mean(axis=0), accelerometer(number)[a:b].mean(0)))
        for a, b in (rests[0], rests[-1])
    ]
    difference = abs(dips[0] - dips[1])
    if number in UNDISTURBED:
        assert difference < SPREAD_MAX_DEG, dips
    else:
        assert difference > DISTURBED_MIN_DEG, dips
