"""Online estimation (magalign.online): the batch fits' statistics updated chunk by chunk.

Without forgetting the online alignment is the batch fit of the same rows to rounding, however
the rows are chunked; with forgetting it is the batch weighted fit with the exponential
weights, and its covariance (for the effective number of samples) is checked against the
scatter of seeded repetitions. The online intrinsic fit is held to the batch fit within a small
fraction of its standard errors.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import magalign as ma
from magalign.models import intrinsic_parameters
from magalign.online import INTRINSIC_AGREEMENT_STDERR, OnlineAlignment, OnlineIntrinsic
from magalign.reductions.batches import FINE_CHUNK_ROWS

pytestmark = pytest.mark.filterwarnings(
    "ignore::magalign.CalibrationWarning", "ignore::magalign.MisfitWarning"
)

# Online and batch sums differ in the order of their additions only: float64 rounding,
# amplified by the solve's condition, stays far below this.
EXACT = 1e-12
ALIGNMENT_CASES = [
    ("linear", "lstsq"),
    ("affine", "lstsq"),
    ("rotation", "lstsq"),
    ("linear", "tls"),
    ("affine", "tls"),
    ("rotation", "tls"),
    ("linear", "quadratic"),
]


def relative(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def uneven_chunks(n, seed, largest=400):
    """Chunk boundaries of random sizes from 0 to ``largest`` rows, empty chunks included."""
    rng = np.random.default_rng(seed)
    bounds, start = [], 0
    while start < n:
        size = int(rng.integers(0, largest)) if rng.random() > 0.1 else 0
        bounds.append((start, min(n, start + size)))
        start += size
    return bounds


def turning(n, seed):
    """A time-ordered pair with a slowly varying misfit: the jackknife covariance is reported."""
    sim = ma.simulate_turning(n, rate_hz=100.0, noise=1.0, rng=seed)
    drift = 30.0 * np.sin(np.arange(n)[:, None] / 300.0 * np.array([1.0, 1.3, 0.7]))
    return sim.reference + drift, sim.sensor


def assert_same_alignment(online, batch, tolerance=EXACT):
    assert online.n_samples == batch.n_samples
    assert online.covariance_kind == batch.covariance_kind
    assert online.noise_model == batch.noise_model
    assert relative(online.matrix, batch.matrix) < tolerance
    if batch.model == "affine":
        # An offset may be near zero: its rounding is that of the field it is summed with.
        assert np.max(np.abs(online.offset - batch.offset)) < tolerance * batch.field_rms
    assert relative(online.residual_rms, batch.residual_rms) < tolerance
    assert relative(online.covariance, batch.covariance) < tolerance
    assert relative(online.effective_samples, batch.effective_samples) < tolerance
    if batch.noise_ratio is not None:
        assert relative(online.noise_ratio, batch.noise_ratio) < tolerance


@pytest.mark.parametrize(("model", "method"), ALIGNMENT_CASES)
def test_online_alignment_is_the_batch_fit_of_all_rows_so_far(model, method):
    reference, sensor = turning(7000, seed=1)
    online = OnlineAlignment(model=model, method=method, chunk_rows=2500)
    for index, (start, stop) in enumerate(uneven_chunks(len(sensor), seed=2)):
        online.update(reference[start:stop], sensor[start:stop])
        if index == 20:  # midway too, on the rows so far
            batch = ma.fit_alignment(
                reference[:stop], sensor[:stop], model=model, method=method, chunk_rows=2500
            )
            assert_same_alignment(online.estimate(), batch)
    batch = ma.fit_alignment(reference, sensor, model=model, method=method, chunk_rows=2500)
    assert batch.covariance_kind.startswith("jackknife") or method == "quadratic"
    assert (online.rows, online.count) == (len(sensor), len(sensor))
    assert_same_alignment(online.estimate(), batch)


def test_online_alignment_with_weights_and_a_current_is_the_batch_fit():
    rng = np.random.default_rng(3)
    reference, sensor = turning(4000, seed=4)
    current = 10.0 + 5.0 * np.sin(np.arange(4000) / 70.0) + rng.normal(0.0, 1.0, 4000)
    reference = reference + np.multiply.outer(current, [3.0, -2.0, 1.0])
    weights = rng.uniform(0.5, 2.0, 4000)
    online = OnlineAlignment(model="affine", method="tls", current=True, current_name="amps")
    for start, stop in uneven_chunks(4000, seed=5):
        online.update(
            reference[start:stop],
            sensor[start:stop],
            weights=weights[start:stop],
            current=current[start:stop],
        )
    batch = ma.fit_alignment(
        reference,
        sensor,
        model="affine",
        method="tls",
        weights=weights,
        current=current,
        current_name="amps",
    )
    fit = online.estimate()
    assert_same_alignment(fit, batch)
    assert relative(fit.interference, batch.interference) < EXACT
    assert fit.current_name == "amps"


def test_a_long_chunk_keeps_the_batch_fits_coarse_blocks():
    # Past FINE_CHUNK_ROWS rows in one chunk the batch fit keeps blocks of 8192 rows, and the
    # online fit regroups its own to match: the jackknife's batches are the same.
    n = FINE_CHUNK_ROWS + 20_000
    reference, sensor = turning(n, seed=6)
    online = OnlineAlignment(model="linear", method="lstsq")
    for start, stop in uneven_chunks(n, seed=7, largest=30_000):
        online.update(reference[start:stop], sensor[start:stop])
    batch = ma.fit_alignment(reference, sensor, model="linear", method="lstsq")
    assert_same_alignment(online.estimate(), batch)


def test_forgetting_is_the_batch_fit_weighted_exponentially():
    sim = ma.simulate(3000, offset=[40.0, -20.0, 10.0], noise=1.0, rng=8)
    factor = 0.998
    n = len(sim.sensor)
    weights = factor ** np.arange(n - 1, -1, -1.0)  # row i of n: λ^(n-1-i)
    effective = weights.sum() ** 2 / np.sum(weights**2)
    for model, method in ALIGNMENT_CASES:
        ratio = 1.0 if method == "tls" else None  # the noise is measured otherwise under both
        online = OnlineAlignment(model=model, method=method, forgetting=factor, noise_ratio=ratio)
        for start, stop in uneven_chunks(n, seed=9):
            online.update(sim.reference[start:stop], sim.sensor[start:stop])
        fit = online.estimate()
        batch = ma.fit_alignment(
            sim.reference,
            sim.sensor,
            model=model,
            method=method,
            weights=weights,
            noise_ratio=ratio,
            time_ordered=False,
        )
        assert relative(fit.matrix, batch.matrix) < EXACT, (model, method)
        assert np.max(np.abs(fit.offset - batch.offset)) < EXACT * batch.field_rms
        assert relative(fit.residual_rms, batch.residual_rms) < EXACT
        # The covariance: the weighted fit's with n_eff - p degrees of freedom, not n - p.
        unknowns = {"linear": 3, "affine": 4, "rotation": 1}[model] if method != "quadratic" else 6
        expected = batch.covariance * (n - unknowns) / (effective - unknowns)
        assert relative(fit.covariance, expected) < EXACT, (model, method)
        assert fit.effective_samples == pytest.approx(effective, rel=EXACT)
        assert "forgetting" in fit.covariance_kind


# Repetitions of the honesty test, and its band: the mean NEES of q parameters over R seeded
# streams has a standard deviation of sqrt(2q / R) where the covariance is right; four of them
# leave a false failure once in 15,000 runs (two-sided normal tail, the mean being ~normal at
# R = 150). The estimated residual covariance adds Hotelling's (ν / (ν - q - 1)) ≈ 1.01 at
# ν ≈ 570 effective samples, well inside the band.
HONESTY_RUNS = 150
HONESTY_SIGMAS = 4.0


@pytest.mark.parametrize(("model", "parameters"), [("rotation", 3), ("linear", 9)])
def test_the_covariance_under_forgetting_is_honest(model, parameters):
    truth_angles = np.array([0.01, -0.02, 0.015])
    half_life = 200.0
    nees, naive = [], []
    for run in range(HONESTY_RUNS):
        sim = ma.simulate(2400, misalignment=truth_angles, noise=5.0, rng=1000 + run)
        online = OnlineAlignment(model=model, method="lstsq", half_life=half_life)
        for start in range(0, 2400, 300):
            online.update(sim.reference[start : start + 300], sim.sensor[start : start + 300])
        fit = online.estimate()
        truth = ma.euler_to_matrix(*truth_angles)
        error = fit.euler - truth_angles if model == "rotation" else (fit.matrix - truth).ravel()
        nees.append(error @ np.linalg.solve(fit.covariance, error))
        # What the weighted fit counting all n rows would claim: far too small.
        scale = (2400 - 3) / (fit.effective_samples - 3)
        naive.append(error @ np.linalg.solve(fit.covariance / scale, error))
    band = HONESTY_SIGMAS * np.sqrt(2.0 * parameters / HONESTY_RUNS)
    assert abs(np.mean(nees) - parameters) < band, np.mean(nees)
    assert np.mean(naive) > parameters + band  # the test can tell a dishonest covariance


def test_online_alignment_refuses_what_the_batch_fit_refuses():
    online = OnlineAlignment(model="affine", method="lstsq")
    with pytest.raises(ma.DegenerateDataError, match=r"needs at least \d samples"):
        online.estimate()
    sim = ma.simulate(200, noise=1.0, rng=10)
    online.update(sim.reference[:3], sim.sensor[:3])
    with pytest.raises(ma.DegenerateDataError, match=r"needs at least \d samples"):
        online.estimate()
    # A turn about one axis only: the sensor's z never changes.
    angle = np.linspace(0.0, 2 * np.pi, 300)
    sensor = np.column_stack([40_000 * np.cos(angle), 40_000 * np.sin(angle), np.full(300, 9e3)])
    planar = OnlineAlignment(model="affine", method="lstsq")
    planar.update(sensor, sensor)
    with pytest.raises(ma.DegenerateDataError) as online_error:
        planar.estimate()
    with pytest.raises(ma.DegenerateDataError) as batch_error:
        ma.fit_alignment(sensor, sensor, model="affine", method="lstsq")
    assert str(online_error.value) == str(batch_error.value)


def test_online_options_and_chunks_are_checked():
    with pytest.raises(ValueError, match=r"between 0 and 1"):
        OnlineAlignment(forgetting=1.0)
    with pytest.raises(ValueError, match=r"not both"):
        OnlineAlignment(forgetting=0.99, half_life=100.0)
    with pytest.raises(ValueError, match=r"positive number of rows"):
        OnlineIntrinsic(half_life=-3.0)
    with pytest.raises(ValueError, match=r"method='quadratic'"):
        OnlineAlignment(model="rotation", method="quadratic")
    with pytest.raises(ValueError, match=r"noise_ratio"):
        OnlineAlignment(method="lstsq", noise_ratio=1.0)
    online = OnlineAlignment(method="lstsq")
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        online.update(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"current=True"):
        online.update(np.ones((4, 3)), np.ones((4, 3)), current=np.ones(4))
    with pytest.raises(ValueError, match=r"with every chunk"):
        OnlineAlignment(current=True).update(np.ones((4, 3)), np.ones((4, 3)))
    with pytest.raises(ValueError, match=r"NaN or inf|finite"):
        online.update(np.full((2, 3), np.nan), np.ones((2, 3)))
    assert online.rows == 0
    online.update(np.ones((3, 3)), np.ones((3, 3)), weights=np.zeros(3))  # no weight: allowed
    assert (online.rows, online.count) == (3, 0)


def tumble(n, noise, seed):
    return ma.simulate_array(n, sensors=2, noise=noise, rng=seed).readings["s2"]


@pytest.mark.parametrize("model", ["ellipsoid", "diagonal", "sphere"])
def test_online_intrinsic_agrees_with_the_batch_fit_within_its_standard_errors(model):
    raw = tumble(12_000, noise=500.0, seed=11)  # 1% of the field
    online = OnlineIntrinsic(model=model, field=50_000.0)
    for start, stop in uneven_chunks(len(raw), seed=12, largest=200):
        online.update(raw[start:stop])
    assert online.linearised
    fit = online.estimate()
    batch = ma.fit_intrinsic(raw, field=50_000.0, model=model)
    difference = intrinsic_parameters(model, fit.offset, fit.matrix) - intrinsic_parameters(
        model, batch.offset, batch.matrix
    )
    assert np.max(np.abs(difference) / batch.stderr) < INTRINSIC_AGREEMENT_STDERR
    assert fit.n_samples == batch.n_samples
    assert fit.residual_rms == pytest.approx(batch.residual_rms, rel=1e-3)
    assert relative(fit.stderr, batch.stderr) < 1e-2
    assert fit.coverage == batch.coverage


def test_a_slow_sweep_is_not_linearised_at_the_fit_of_one_cap():
    # Rows ordered by their z: the first ones see one cap of the sphere only, whose fit is far
    # off; the warm-up lasts until the rows kept cover the sphere (WARM_UP_COVERAGE).
    raw = tumble(12_000, noise=500.0, seed=15)
    jitter = np.random.default_rng(16).normal(0.0, 3000.0, len(raw))
    raw = raw[np.argsort(raw[:, 2] + jitter)]
    online = OnlineIntrinsic(model="ellipsoid", field=50_000.0)
    for start in range(0, len(raw), 100):
        online.update(raw[start : start + 100])
        if start == 1000:
            assert not online.linearised
    assert online.linearised
    fit = online.estimate()
    batch = ma.fit_intrinsic(raw, field=50_000.0)
    difference = intrinsic_parameters("ellipsoid", fit.offset, fit.matrix) - (
        intrinsic_parameters("ellipsoid", batch.offset, batch.matrix)
    )
    assert np.max(np.abs(difference) / batch.stderr) < INTRINSIC_AGREEMENT_STDERR


def test_online_intrinsic_fits_a_currents_interference_as_the_batch_fit():
    rng = np.random.default_rng(17)
    raw = tumble(8000, noise=100.0, seed=18)
    current = 20.0 + 10.0 * np.sin(np.arange(8000) / 300.0) + rng.normal(0.0, 2.0, 8000)
    raw = raw + np.multiply.outer(current, [15.0, -8.0, 4.0])  # nT per A
    online = OnlineIntrinsic(field=50_000.0, current=True, current_name="amps")
    for start, stop in uneven_chunks(len(raw), seed=19, largest=200):
        online.update(raw[start:stop], current=current[start:stop])
    fit = online.estimate()
    batch = ma.fit_intrinsic(raw, field=50_000.0, current=current, current_name="amps")

    def parameters(result):
        return np.concatenate(
            [intrinsic_parameters("ellipsoid", result.offset, result.matrix), result.interference]
        )

    difference = parameters(fit) - parameters(batch)
    assert np.max(np.abs(difference) / batch.stderr) < INTRINSIC_AGREEMENT_STDERR
    assert fit.current_name == "amps"
    # A current that does not vary is refused, as the batch fit of the rows kept refuses it.
    still = OnlineIntrinsic(field=50_000.0, current=True, warm_up_rows=10**6)
    still.update(raw, current=np.full(len(raw), 5.0))
    with pytest.raises(ma.DegenerateDataError, match=r"does not vary"):
        still.estimate()


def test_online_intrinsic_is_the_batch_fit_during_its_warm_up():
    raw = tumble(400, noise=100.0, seed=13)
    online = OnlineIntrinsic(model="ellipsoid", field=50_000.0, warm_up_rows=1000)
    with pytest.raises(ma.DegenerateDataError, match=r"No readings yet"):
        online.estimate()
    online.update(raw[:5])
    with pytest.raises(ma.DegenerateDataError, match=r"needs at least as many"):
        online.estimate()
    online.update(raw[5:])
    assert not online.linearised
    batch = ma.fit_intrinsic(raw, field=50_000.0)
    fit = online.estimate()
    np.testing.assert_array_equal(fit.matrix, batch.matrix)
    np.testing.assert_array_equal(fit.offset, batch.offset)


def test_online_intrinsic_with_forgetting_follows_a_changed_offset():
    # The offset jumps by 2000 nT halfway (a magnet mounted nearby): with a half-life of 300
    # rows the estimate has forgotten the old one 4000 rows later, as the weighted batch fit has.
    raw = tumble(8000, noise=200.0, seed=14)
    raw[4000:] += [2000.0, 0.0, 0.0]
    online = OnlineIntrinsic(model="ellipsoid", field=50_000.0, half_life=300.0)
    for start in range(0, 8000, 250):
        online.update(raw[start : start + 250])
    fit = online.estimate()
    batch = ma.fit_intrinsic(raw[4000:], field=50_000.0)
    assert abs(fit.offset[0] - batch.offset[0]) < 4.0 * fit.stderr[0]
    assert "forgetting" in fit.covariance_kind
    assert fit.effective_samples == pytest.approx(2 / (1 - 2 ** (-1 / 300)), rel=0.01)


def test_the_package_exports_the_online_estimators():
    assert ma.OnlineAlignment is OnlineAlignment
    assert ma.OnlineIntrinsic is OnlineIntrinsic
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert isinstance(OnlineAlignment().rows, int)
