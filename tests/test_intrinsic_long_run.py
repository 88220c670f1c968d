"""Covariances of intrinsic fits whose residuals are correlated in time (jackknife over batches).

Each case simulates recordings of N_SAMPLES readings in time order: a sensor with intrinsic
errors (offsets up to 500 nT, gains within 2 %, axes up to 1° off, as in
``test_intrinsic_statistics.py``) turning smoothly through the sphere in a 50,000 nT field, with
noise on the raw readings that is white or AR(1) with coefficient ``rho``. Each error against
the truth (in magalign's symmetric gauge) is whitened by the fit's own covariance (NEES).

- Correlated noise: the independent-residual covariance is too small by about the long-run
  factor of the noise, ``(1 + rho) / (1 - rho)`` (19 at ``rho = 0.9``; the direction of the
  readings, which projects the noise onto the residual, hardly turns over the noise's
  correlation time of ten readings), so its NEES has about 19 times the chi-square mean. The
  fit must report the jackknife over ``B`` batches, whose NEES follows Hotelling's T² with
  ``nu = B - 1``: ``nu q / (nu - q + 1) · F(q, nu - q + 1)``, of mean ``nu q / (nu - q - 1)``.
  The mean over trials is asked to lie within SIGMAS Monte-Carlo standard deviations of that
  mean (from the F distribution), widened by the batch-means bias of the simulated
  correlation: a batch of ``L`` readings of AR(1) noise underestimates its long-run variance
  by about ``2 rho / (L (1 - rho²))`` (1.9 % here).
- White noise: the fit keeps the independent covariance in all but a few percent of the
  trials, and those kept have a chi-square NEES. The false alarms are more frequent than the
  0.2 % of the decision rule's nominal rate: each batch of a smooth path sees the field from a
  narrow range of directions, and where batches weigh the parameters unequally the jackknife
  overstates the variance (the Efron-Stein inequality; about 20 % on this path, measured), so
  the long-run factor has a white-noise mean of about 1.2 and about 5 % of trials cross the
  threshold. WHITE_SWITCH_FRACTION bounds them at twice that.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import signal, stats
from scipy.linalg import polar

import magalign as ma
from magalign.estimators.intrinsic import fit_intrinsic_source
from magalign.estimators.long_run import BATCHES, FEW_BATCHES, INDEPENDENT, UNORDERED
from magalign.reductions import ArraySource

FIELD_NT = 50_000.0
N_SAMPLES = 16_384
NOISE_NT = 20.0
RHO = 0.9
SEED = 20_261_217
SIGMAS = 4.0
JACKKNIFE = f"jackknife over {BATCHES} batches"
# Trials of each Monte-Carlo case, and of the correlated ones refitted as if unordered.
TRIALS = {"ellipsoid": 150, "sphere": 100}
WHITE_TRIALS = 200
UNORDERED_TRIALS = 30
# White noise: at most this fraction of trials may switch to the jackknife (about 5 % expected,
# module docstring; a binomial count of mean 10 in 200 trials exceeds 20 with probability 0.2 %).
WHITE_SWITCH_FRACTION = 0.10

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
RECORDING = DATA / "qmc5883l_raw_calibration_filtered.csv"
WARM_UP = 3000  # samples of the recording's stationary start (60 s at 50 Hz)


def turning_directions(n: int, rng: np.random.Generator) -> np.ndarray:
    """Unit directions ``(n, 3)`` turning smoothly over the sphere, in time order."""
    t = np.linspace(0.0, 1.0, n)
    angles = np.stack([7.0 * t, 3.0 * t + 0.4, 5.0 * t], axis=1) * 2.0 * np.pi
    angles += rng.uniform(0.0, 2.0 * np.pi, (1, 3))
    directions = np.stack(
        [
            np.sin(angles[:, 0]) * np.cos(angles[:, 1]),
            np.sin(angles[:, 0]) * np.sin(angles[:, 2]),
            np.cos(angles[:, 0]),
        ],
        axis=1,
    )
    return directions / np.linalg.norm(directions, axis=1, keepdims=True)


def ar1(n: int, rho: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """AR(1) noise ``(n, 3)`` of stationary standard deviation ``sigma`` (white for rho 0)."""
    if rho == 0.0:
        return rng.normal(scale=sigma, size=(n, 3))
    drive = rng.normal(scale=sigma * np.sqrt(1.0 - rho**2), size=(n, 3))
    start = rng.normal(scale=sigma, size=(1, 3))
    return np.asarray(signal.lfilter([1.0], [1.0, -rho], drive, axis=0, zi=rho * start)[0])


def simulate(
    model: str, rho: float, rng: np.random.Generator, n: int = N_SAMPLES
) -> tuple[np.ndarray, np.ndarray]:
    """Raw readings of one sensor turned in time order, and its parameters in magalign's gauge."""
    offset = rng.uniform(-500.0, 500.0, 3)
    gains = 1.0 + rng.uniform(-0.02, 0.02, 3)
    if model == "sphere":
        sensitivity = gains[0] * np.eye(3)
    else:
        skew = np.tril(np.deg2rad(rng.uniform(-1.0, 1.0, (3, 3))), -1)
        sensitivity = np.diag(gains) @ (np.eye(3) + np.sin(skew))
    field = FIELD_NT * turning_directions(n, rng)
    raw = field @ sensitivity.T + offset + ar1(n, rho, NOISE_NT, rng)
    _, symmetric = polar(np.linalg.inv(sensitivity))  # K⁻¹ = R P: P is the truth
    matrix = symmetric[np.triu_indices(3)] if model == "ellipsoid" else symmetric[:1, 0]
    return raw, np.concatenate([offset, matrix])


def nees(fit: ma.Intrinsic, truth: np.ndarray) -> float:
    error = fit.parameters - truth
    return float(error @ np.linalg.solve(fit.covariance, error))


def hotelling_mean_and_sd(q: int, nu: int) -> tuple[float, float]:
    scale = nu * q / (nu - q + 1)
    f = stats.f(q, nu - q + 1)
    return scale * float(f.mean()), scale * float(f.std())


@pytest.mark.parametrize("model", sorted(TRIALS))
def test_correlated_noise_gets_a_jackknife_covariance_that_holds(model):
    rng = np.random.default_rng([SEED, len(model)])
    jackknife, independent, kinds, effective = [], [], [], []
    for trial in range(TRIALS[model]):
        raw, truth = simulate(model, RHO, rng)
        fit = ma.fit_intrinsic(raw, field=FIELD_NT, model=model)
        assert fit.converged
        jackknife.append(nees(fit, truth))
        kinds.append(fit.covariance_kind)
        effective.append(fit.effective_samples)
        if trial < UNORDERED_TRIALS:
            plain = ma.fit_intrinsic(raw, field=FIELD_NT, model=model, time_ordered=False)
            independent.append(nees(plain, truth))
    assert all(kind == JACKKNIFE for kind in kinds), set(kinds)
    q = truth.size
    mean, sd = hotelling_mean_and_sd(q, BATCHES - 1)
    bias = 2.0 * RHO / (N_SAMPLES / BATCHES * (1.0 - RHO**2))
    tolerance = SIGMAS * sd / np.sqrt(len(jackknife)) + bias * mean
    assert abs(np.mean(jackknife) - mean) < tolerance, (np.mean(jackknife), mean, tolerance)
    # The independent covariance: NEES about q times the long-run factor, not q.
    factor = (1.0 + RHO) / (1.0 - RHO)
    chi2_high = stats.chi2(len(independent) * q).ppf(1.0 - 1e-6) / len(independent)
    assert np.mean(independent) > max(10.0 * chi2_high, 0.5 * factor * q), np.mean(independent)
    # The effective samples, N over the measured factor: within its spread over trials (about
    # sqrt(2 / 31) = 25 % for one parameter, less for the trace over q).
    assert np.median(effective) == pytest.approx(N_SAMPLES / factor, rel=0.3)


def test_white_noise_keeps_the_independent_covariance():
    rng = np.random.default_rng([SEED, 0])
    kept, switched = [], 0
    for _ in range(WHITE_TRIALS):
        raw, truth = simulate("ellipsoid", 0.0, rng)
        fit = ma.fit_intrinsic(raw, field=FIELD_NT)
        if fit.covariance_kind == INDEPENDENT:
            kept.append(nees(fit, truth))
            assert fit.effective_samples == N_SAMPLES
        else:
            assert fit.covariance_kind == JACKKNIFE
            switched += 1
    assert switched <= WHITE_SWITCH_FRACTION * WHITE_TRIALS, switched
    interval = stats.chi2(len(kept) * truth.size).interval(0.99)
    assert interval[0] < np.sum(kept) < interval[1], np.mean(kept)


def test_rows_declared_out_of_time_order_keep_the_independent_covariance():
    rng = np.random.default_rng([SEED, 1])
    raw, _ = simulate("ellipsoid", RHO, rng)
    ordered = ma.fit_intrinsic(raw, field=FIELD_NT)
    unordered = ma.fit_intrinsic(raw, field=FIELD_NT, time_ordered=False)
    assert ordered.covariance_kind == JACKKNIFE
    assert unordered.covariance_kind == UNORDERED == "independent (rows not in time order)"
    assert unordered.effective_samples == N_SAMPLES
    np.testing.assert_array_equal(ordered.parameters, unordered.parameters)
    assert np.all(ordered.stderr > 2.0 * unordered.stderr)
    # The same through a source of several chunks: blocks merged in row order. Chunks of a
    # multiple of the 128-row block give the same blocks, so the same covariance to rounding;
    # other chunks move the batch boundaries by up to a block.
    source = ArraySource({"readings": raw})
    chunked = fit_intrinsic_source(source, field=FIELD_NT, chunk_rows=4096)
    assert chunked.covariance_kind == JACKKNIFE
    scale = np.sqrt(np.outer(np.diag(ordered.covariance), np.diag(ordered.covariance)))
    np.testing.assert_allclose(chunked.covariance / scale, ordered.covariance / scale, atol=1e-6)
    uneven = fit_intrinsic_source(source, field=FIELD_NT, chunk_rows=5000)
    assert uneven.covariance_kind == JACKKNIFE
    robust = ma.fit_intrinsic(raw, field=FIELD_NT, loss="huber", time_ordered=False)
    assert robust.covariance_kind == UNORDERED
    assert ma.fit_intrinsic(raw, field=FIELD_NT, loss="huber").covariance_kind == JACKKNIFE


def test_few_rows_cannot_measure_a_correlation():
    rng = np.random.default_rng([SEED, 2])
    raw, _ = simulate("ellipsoid", RHO, rng, n=1000)  # 8 blocks of 128 rows
    fit = ma.fit_intrinsic(raw, field=FIELD_NT)
    assert fit.covariance_kind == FEW_BATCHES
    assert fit.effective_samples == 1000


def test_the_kind_survives_the_json_round_trip_and_old_files_load():
    rng = np.random.default_rng([SEED, 3])
    raw, _ = simulate("ellipsoid", RHO, rng)
    fit = ma.fit_intrinsic(raw, field=FIELD_NT)
    again = ma.Intrinsic.from_json(fit.to_json())
    assert again.covariance_kind == fit.covariance_kind == JACKKNIFE
    assert again.effective_samples == pytest.approx(fit.effective_samples)
    assert fit.effective_samples < N_SAMPLES / 5
    old = fit.to_dict()
    del old["covariance_kind"], old["effective_samples"]
    before = ma.Intrinsic.from_json(json.dumps(old))
    assert before.covariance_kind == INDEPENDENT
    assert before.effective_samples is None


def test_array_parts_carry_their_kinds():
    rng = np.random.default_rng([SEED, 4])
    raw, _ = simulate("ellipsoid", RHO, rng)
    other = raw @ ma.euler_to_matrix(0.02, -0.01, 0.03).T + ar1(N_SAMPLES, RHO, NOISE_NT, rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.CalibrationWarning)
        array = ma.fit_array({"a": raw, "b": other}, reference="a", field=FIELD_NT)
        unordered = ma.fit_array(
            {"a": raw, "b": other}, reference="a", field=FIELD_NT, time_ordered=False
        )
    assert {part.covariance_kind for part in array.intrinsics.values()} == {JACKKNIFE}
    assert {part.covariance_kind for part in unordered.intrinsics.values()} == {UNORDERED}
    assert array.alignments["b"].covariance_kind == JACKKNIFE
    assert unordered.alignments["b"].covariance_kind == UNORDERED
    again = ma.ArrayCalibration.from_json(array.to_json())
    for name, part in array.intrinsics.items():
        assert again.intrinsics[name].covariance_kind == part.covariance_kind
        assert again.intrinsics[name].effective_samples == pytest.approx(part.effective_samples)


@pytest.mark.skipif(not RECORDING.exists(), reason=f"{RECORDING} is not there")
def test_the_real_recording_is_found_correlated():
    # A QMC5883L tumbled by hand (test_intrinsic_real.py): its residuals, 1.3 times what the
    # sensor's noise alone leaves, are mostly what no ellipsoid describes, and that part
    # follows the path: correlated over hundreds of readings.
    tumbling = np.loadtxt(RECORDING, delimiter=",", skiprows=3)[WARM_UP:]
    for model in ("sphere", "diagonal", "ellipsoid"):
        fit = ma.fit_intrinsic(tumbling, model=model, unit="counts")
        assert fit.covariance_kind == JACKKNIFE, model
        assert fit.effective_samples < 0.1 * fit.n_samples, (model, fit.effective_samples)
        plain = ma.fit_intrinsic(tumbling, model=model, unit="counts", time_ordered=False)
        assert np.all(fit.stderr > 2.0 * plain.stderr), model
