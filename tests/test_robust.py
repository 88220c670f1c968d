"""Robust fits: 5 % of spikes of 1000 nT do not move the estimate; plain least squares moves."""

from __future__ import annotations

import numpy as np
import pytest

import magalign as ma
from magalign import fit_alignment_robust, fit_intrinsic_robust

pytestmark = pytest.mark.filterwarnings("ignore::magalign.CalibrationWarning")

SPIKE_NT = 1000.0
SPIKE_FRACTION = 0.05
# The requirement: the robust estimate within 3x the error of the clean fit.
ROBUST_ERROR_FACTOR = 3.0
# Plain least squares is "broken" when its error is 20x the clean one or more (measured
# ~100-250x for these spikes).
BROKEN_FACTOR = 20.0


def spiked(values, rng):
    values = values.copy()
    count = int(SPIKE_FRACTION * len(values))
    rows = rng.choice(len(values), count, replace=False)
    values[rows] += rng.choice([-1.0, 1.0], (count, 3)) * SPIKE_NT
    return values, rows


def matrix_error(fit, truth):
    return float(np.sqrt(np.mean((fit.matrix - truth) ** 2)))


@pytest.mark.parametrize("model", ["linear", "affine", "rotation"])
@pytest.mark.parametrize("loss", ["huber", "tukey"])
def test_spikes_do_not_move_the_robust_alignment(model, loss):
    rng = np.random.default_rng(1)
    sim = ma.simulate(2000, misalignment=[0.01, 0.02, -0.01], noise=1.0, rng=2)
    # The clean fit's expected RMS error, from its own covariance (not one lucky draw).
    clean = ma.fit_alignment(sim.reference, sim.sensor, model=model)
    expected = np.sqrt(np.mean(clean.stderr[:9] ** 2)) if model != "rotation" else None
    reference, rows = spiked(sim.reference, rng)
    plain = ma.fit_alignment(reference, sim.sensor, model=model)
    robust = fit_alignment_robust(reference, sim.sensor, model=model, loss=loss)
    truth = sim.truth.matrix
    scale = max(matrix_error(clean, truth), expected or 0.0)
    assert matrix_error(robust.result, truth) < ROBUST_ERROR_FACTOR * scale
    assert matrix_error(plain, truth) > BROKEN_FACTOR * scale
    flagged = np.flatnonzero(robust.outliers)
    assert set(rows) <= set(flagged)  # every spike reported
    assert len(set(flagged) - set(rows)) <= 0.002 * len(reference)  # few clean ones


def test_huber_on_clean_data_is_nearly_least_squares():
    sim = ma.simulate(2000, noise=1.0, rng=3)
    plain = ma.fit_alignment(sim.reference, sim.sensor)
    robust = fit_alignment_robust(sim.reference, sim.sensor)
    # Huber's loss at k = 2.5 down-weights ~10 % of clean samples only slightly: the two
    # estimates differ by a fraction of the standard error.
    assert np.max(np.abs(robust.result.matrix - plain.matrix) / plain.stderr.reshape(3, 3)) < 0.5
    assert robust.outliers.sum() <= 2


def test_spikes_do_not_move_the_robust_intrinsic_calibration():
    rng = np.random.default_rng(4)
    sim = ma.simulate_array(3000, sensors=2, noise=0.5, rng=5)
    truth = sim.truth["s2"]
    clean = ma.fit_intrinsic(sim.readings["s2"], field=50_000.0)
    raw, rows = spiked(sim.readings["s2"], rng)
    plain = ma.fit_intrinsic(raw, field=50_000.0)
    robust = fit_intrinsic_robust(raw, field=50_000.0, loss="tukey")
    scale = max(np.abs(clean.offset - truth.offset).max(), np.sqrt(np.mean(clean.stderr[:3] ** 2)))
    assert np.abs(robust.result.offset - truth.offset).max() < ROBUST_ERROR_FACTOR * scale
    assert np.abs(plain.offset - truth.offset).max() > BROKEN_FACTOR * scale
    assert set(rows) <= set(np.flatnonzero(robust.outliers))


def test_unknown_loss_is_refused():
    sim = ma.simulate(100, rng=6)
    with pytest.raises(ValueError, match="Unknown `loss` 'cauchy'"):
        fit_alignment_robust(sim.reference, sim.sensor, loss="cauchy")


def test_robust_keyword_of_the_fits_gives_the_robust_result():
    rng = np.random.default_rng(7)
    sim = ma.simulate(1000, misalignment=[0.01, 0.0, 0.0], noise=1.0, rng=8)
    reference, _ = spiked(sim.reference, rng)
    by_keyword = ma.fit_alignment(reference, sim.sensor, model="rotation", loss="tukey")
    direct = fit_alignment_robust(reference, sim.sensor, model="rotation", loss="tukey").result
    assert by_keyword == direct
    with pytest.raises(ValueError, match="reweights least squares or errors in variables, not"):
        ma.fit_alignment(reference, sim.sensor, method="quadratic", loss="huber")
    array = ma.simulate_array(1500, sensors=2, noise=0.5, rng=9)
    raw, _ = spiked(array.readings["s2"], rng)
    keyword = ma.fit_intrinsic(raw, field=50_000.0, loss="huber")
    np.testing.assert_array_equal(
        keyword.offset, fit_intrinsic_robust(raw, field=50_000.0).result.offset
    )


def test_the_robust_affine_fit_does_not_collapse_onto_a_rest():
    # Issue 9: a rest of 3000 samples, then 6000 turning ones with a smooth field error of
    # 1.5 µT along the path (a lab's field is never quite uniform). With its scale taken from
    # the samples it still weighted, Tukey's fit used to keep only the rest (30 % of the data,
    # 0.1 % of the turning samples) and report a matrix fitted to one pose.
    rng = np.random.default_rng(11)
    n_move, n_rest = 6000, 3000
    sim = ma.simulate_turning(n_move, rate_hz=100.0, noise=0.15, rng=12)
    t = np.arange(n_move) / 100.0
    error = 1500.0 * np.column_stack([np.sin(0.3 * t), np.cos(0.17 * t), np.sin(0.11 * t + 1)])
    reference = np.vstack(
        [sim.reference[0] + rng.normal(0, 0.15, (n_rest, 3)), sim.reference + error]
    )
    sensor = np.vstack([sim.sensor[0] + rng.normal(0, 0.15, (n_rest, 3)), sim.sensor])
    robust = fit_alignment_robust(reference, sensor, model="affine", loss="tukey")
    turning = robust.weights[n_rest:]
    assert np.mean(turning > 0.5) > 0.5  # most of the turning samples keep their weight
    plain = ma.fit_alignment(reference, sensor, model="affine")
    departure = np.linalg.norm(robust.result.matrix - plain.matrix) / np.linalg.norm(plain.matrix)
    assert departure < 0.05


def test_a_robust_fit_that_sets_most_data_aside_says_so():
    # Nearly half the samples disagree wildly (another sensor's readings): the fit still finds
    # the rotation of the rest, and warns that it set aside not spikes but much of the data.
    rng = np.random.default_rng(13)
    sim = ma.simulate(2000, misalignment=[0.01, 0.0, 0.0], noise=1.0, rng=14)
    reference = sim.reference.copy()
    reference[:960] = rng.normal(0.0, 30_000.0, (960, 3))
    with pytest.warns(ma.CalibrationWarning, match=r"only 4\d% of their weight"):
        robust = fit_alignment_robust(reference, sim.sensor, model="rotation", loss="tukey")
    assert np.all(np.abs(robust.result.euler - [0.01, 0.0, 0.0]) < 5 * robust.result.stderr)
