"""The default method: errors in variables with the noise ratio measured from the rows.

Three parts. The noise statistic (:mod:`magalign.reductions.noise`): each sensor's white-noise
variance from 4th differences of consecutive rows, recovered within the spread that theory
gives for it, and refused as not measurable for rows out of time order, coloured noise or too
few rows. The default fit: unbiased at 1% noise on both sensors where least squares is not,
and on the bound with either side exact (measured or declared; the exact reference by the
reverse regression). The record: the noise model in the result, its summary and its JSON.

Tolerances. A variance estimated from ``n`` 4th differences of white Gaussian noise has
relative variance ``2 Σ_l ρ(l)² / n``, with ``ρ`` the autocorrelation of the difference filter
(:func:`relative_variance`); errors of the fits are judged against the Cramér-Rao bound
(``ma.crlb``) of the recording's noise-free readings, ``Z`` bound standard errors for a
false-failure rate of 1e-6 per quantity.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats

import magalign as ma
from magalign.cli import main
from magalign.estimators.alignment import alignment_moments, solve_alignment
from magalign.estimators.tls import solve_reverse_regression, solve_total_least_squares
from magalign.io.files import write_sensors
from magalign.models import NOISE_MODELS
from magalign.reductions.alignment import AlignmentMoments
from magalign.reductions.engine import accumulate
from magalign.reductions.noise import (
    MINIMUM_DIFFERENCES,
    NOISE_ORDER,
    NOISE_ROWS_PER_CHUNK,
    DifferenceNoise,
)
from magalign.report import alignment_summary

FIELD_NT = 50_000.0
MEMS_NOISE_NT = 500.0  # 1% of the field on every component of a sensor
RATE_HZ = 100.0
SEED = 20_250_601
Z = float(stats.norm.isf(1e-6 / 2))  # 4.89
MATRIX = 1.02 * ma.euler_to_matrix(0.2, -0.3, 0.1)


def relative_variance(count: int) -> float:
    """Relative variance of one axis's variance estimate from ``count`` 4th differences."""
    coefficients = np.array(
        [(-1.0) ** (NOISE_ORDER - j) * math.comb(NOISE_ORDER, j) for j in range(NOISE_ORDER + 1)]
    )
    rho = np.correlate(coefficients, coefficients, "full") / np.sum(coefficients**2)
    return float(2.0 * np.sum(rho**2) / count)


def turning(n, *, reference_noise, sensor_noise, rng, matrix=MATRIX):
    """A pair turning smoothly (rows in time order), each sensor with its own white noise."""
    exact = ma.simulate_turning(n, rate_hz=RATE_HZ, misalignment=matrix, field=FIELD_NT)
    reference = exact.reference + rng.normal(0.0, reference_noise, exact.reference.shape)
    sensor = exact.sensor + rng.normal(0.0, sensor_noise, exact.sensor.shape)
    return exact, reference, sensor


# --- The noise statistic ------------------------------------------------------------------


@pytest.mark.parametrize(("reference_noise", "sensor_noise"), [(1.0, 3.0), (500.0, 200.0)])
def test_each_axis_variance_is_recovered_within_its_spread(reference_noise, sensor_noise):
    rng = np.random.default_rng([SEED, 1])
    _, reference, sensor = turning(
        NOISE_ROWS_PER_CHUNK, reference_noise=reference_noise, sensor_noise=sensor_noise, rng=rng
    )
    noise = DifferenceNoise.from_chunk(reference, sensor)
    assert noise.count == NOISE_ROWS_PER_CHUNK - NOISE_ORDER
    assert noise.measurable, noise.reason
    spread = math.sqrt(relative_variance(noise.count))  # 2.5 %
    for estimate, sigma in (
        (noise.reference_variance, reference_noise),
        (noise.sensor_variance, sensor_noise),
    ):
        assert estimate.shape == (3,)
        np.testing.assert_array_less(np.abs(estimate / sigma**2 - 1.0), Z * spread)
    assert noise.reference_sigma == pytest.approx(reference_noise, rel=Z * spread)
    assert noise.sensor_sigma == pytest.approx(sensor_noise, rel=Z * spread)


def test_the_measured_ratio_is_right_with_unequal_noise():
    # κ̂² = v̂_s / v̂_r, each pooled over three axes: relative variance 2 · rv / 3; κ̂ half that
    # in relative standard deviation.
    rng = np.random.default_rng([SEED, 2])
    _, reference, sensor = turning(30_000, reference_noise=100.0, sensor_noise=400.0, rng=rng)
    moments = accumulate(alignment_moments("linear", "tls"), reference, sensor, chunk_rows=10_000)
    noise = moments.noise
    assert noise is not None
    assert noise.measurable
    assert noise.count == 3 * (NOISE_ROWS_PER_CHUNK - NOISE_ORDER)  # within each chunk only
    spread = 0.5 * math.sqrt(2.0 * relative_variance(noise.count) / 3.0)
    assert noise.noise_ratio == pytest.approx(4.0, rel=Z * spread)
    fit = ma.fit_alignment(reference, sensor, chunk_rows=10_000)
    assert (fit.method, fit.noise_model) == ("tls", "measured")
    assert fit.noise_ratio == noise.noise_ratio


def test_differences_do_not_cross_chunks_and_merge_by_addition():
    rng = np.random.default_rng([SEED, 3])
    _, reference, sensor = turning(500, reference_noise=1.0, sensor_noise=1.0, rng=rng)
    # A jump between the chunks (as between two files) would dominate any difference across it.
    sensor[250:] += 10_000.0
    first = DifferenceNoise.from_chunk(reference[:250], sensor[:250])
    second = DifferenceNoise.from_chunk(reference[250:], sensor[250:])
    merged = first.merge(second)
    assert merged.count == 2 * (250 - NOISE_ORDER)
    np.testing.assert_array_equal(merged.noise_sums, first.noise_sums + second.noise_sums)
    assert merged.sensor_sigma < 2.0
    whole = DifferenceNoise.from_chunk(reference, sensor)
    assert whole.sensor_sigma > 100.0  # the jump, seen by the differences across it


def test_rows_of_zero_weight_are_left_out_of_the_differences():
    rng = np.random.default_rng([SEED, 4])
    _, reference, sensor = turning(2000, reference_noise=2.0, sensor_noise=2.0, rng=rng)
    spiked = reference.copy()
    spiked[::100] += 5_000.0
    weights = np.ones(2000)
    weights[::100] = 0.0
    clean = DifferenceNoise.from_chunk(reference, sensor)
    weighted = DifferenceNoise.from_chunk(spiked, sensor, weights)
    assert weighted.count == clean.count - 20 * (NOISE_ORDER + 1) + NOISE_ORDER
    spread = math.sqrt(relative_variance(weighted.count))
    np.testing.assert_array_less(np.abs(weighted.reference_variance / 4.0 - 1.0), Z * spread)
    assert weighted.measurable


def test_rows_out_of_time_order_are_not_measurable_and_the_fit_assumes_equal_noise():
    rng = np.random.default_rng([SEED, 5])
    _, reference, sensor = turning(5000, reference_noise=50.0, sensor_noise=200.0, rng=rng)
    order = rng.permutation(5000)
    noise = DifferenceNoise.from_chunk(reference[order], sensor[order])
    assert not noise.measurable
    assert "not in time order" in noise.reason
    assert noise.noise_ratio is None
    fit = ma.fit_alignment(reference[order], sensor[order])
    assert (fit.noise_model, fit.noise_ratio) == ("equal (not measurable)", 1.0)
    # And orientations drawn at random (ma.simulate) are rows out of time order.
    sim = ma.simulate(2000, noise=1.0, rng=6)
    assert ma.fit_alignment(sim.reference, sim.sensor).noise_model == "equal (not measurable)"


def test_coloured_noise_and_too_few_rows_are_not_measurable():
    rng = np.random.default_rng([SEED, 6])
    exact, reference, sensor = turning(5000, reference_noise=0.0, sensor_noise=0.0, rng=rng)
    # Noise through a 2-tap moving average (none left at the Nyquist frequency): its 4th and
    # 6th differences give variances in the ratio 1.4.
    white = rng.normal(0.0, 5.0, (5001, 6))
    coloured = (white[:-1] + white[1:]) / 2.0
    noise = DifferenceNoise.from_chunk(reference + coloured[:, :3], sensor + coloured[:, 3:])
    assert not noise.measurable
    assert "4th and 6th differences" in noise.reason
    few = DifferenceNoise.from_chunk(reference[:50], sensor[:50])
    assert not few.measurable
    assert str(MINIMUM_DIFFERENCES) in few.reason
    exact_noise = DifferenceNoise.from_chunk(exact.reference, exact.sensor)
    assert not exact_noise.measurable
    assert "exact readings" in exact_noise.reason


def test_rows_not_in_time_order_can_be_declared():
    rng = np.random.default_rng([SEED, 7])
    _, reference, sensor = turning(5000, reference_noise=50.0, sensor_noise=200.0, rng=rng)
    moments = accumulate(alignment_moments("linear", "tls"), reference, sensor)
    assert solve_alignment(moments).noise_model == "measured"
    unordered = solve_alignment(moments, time_ordered=False)
    assert (unordered.noise_model, unordered.noise_ratio) == ("equal (not measurable)", 1.0)
    without = AlignmentMoments(moments.linear, None, None)
    assert solve_alignment(without).noise_model == "equal (not measurable)"


# --- The default fit: on the bound where least squares is not -------------------------------


def bound_z(fit, exact, *, reference_noise, sensor_noise):
    """Errors of the matrix entries in standard errors of the Cramér-Rao bound, (9,)."""
    bound = ma.crlb(
        exact.sensor, noise=sensor_noise, reference_noise=reference_noise, matrix=MATRIX
    )
    return (fit.matrix.ravel() - MATRIX.ravel()) / bound.stderr


def diagonal_mean(z):
    """Mean of the three diagonal entries' z (the dilution shrinks them alike)."""
    return float(np.mean(z[[0, 4, 8]]))


@pytest.fixture(scope="module")
def mems_pair():
    rng = np.random.default_rng([SEED, 8])
    return turning(100_000, reference_noise=MEMS_NOISE_NT, sensor_noise=MEMS_NOISE_NT, rng=rng)


def test_the_default_is_unbiased_at_one_percent_noise_on_both_sensors(mems_pair):
    # Least squares shrinks H by 3 σ_s² / F² relatively: 3.9 bound standard errors of each
    # diagonal entry at N = 1e5 (their mean, a sum of nearly independent z, is then a
    # standard normal times about 1/√3 plus that bias). The default must show none.
    exact, reference, sensor = mems_pair
    noise = {"reference_noise": MEMS_NOISE_NT, "sensor_noise": MEMS_NOISE_NT}
    default = ma.fit_alignment(reference, sensor)
    lstsq = ma.fit_alignment(reference, sensor, method="lstsq")
    assert (default.method, default.noise_model) == ("tls", "measured")
    assert default.noise_ratio == pytest.approx(1.0, rel=0.05)
    z_default = bound_z(default, exact, **noise)
    z_lstsq = bound_z(lstsq, exact, **noise)
    assert np.abs(z_default).max() < Z
    assert abs(diagonal_mean(z_default)) < Z / math.sqrt(3.0)
    assert diagonal_mean(z_lstsq) < -2.5  # the dilution the default removes


@pytest.mark.parametrize("exact_side", ["sensor", "reference"])
def test_either_side_exact_is_on_the_bound_measured_or_declared(exact_side):
    rng = np.random.default_rng([SEED, 9, exact_side == "sensor"])
    noise = {
        "reference_noise": 0.0 if exact_side == "reference" else MEMS_NOISE_NT,
        "sensor_noise": 0.0 if exact_side == "sensor" else MEMS_NOISE_NT,
    }
    exact, reference, sensor = turning(100_000, rng=rng, **noise)
    declared_ratio = 0.0 if exact_side == "sensor" else math.inf
    measured = ma.fit_alignment(reference, sensor)
    declared = ma.fit_alignment(reference, sensor, noise_ratio=declared_ratio)
    equal = ma.fit_alignment(reference, sensor, noise_ratio=1.0)
    assert (measured.noise_model, measured.noise_ratio) == ("measured", declared_ratio)
    assert (declared.noise_model, declared.noise_ratio) == (f"{exact_side} exact", declared_ratio)
    for fit in (measured, declared):
        z = bound_z(fit, exact, **noise)
        assert np.abs(z).max() < Z
        assert abs(diagonal_mean(z)) < Z / math.sqrt(3.0)
    # Assuming noise on the exact side corrects a dilution that is not there, or half of it.
    assert abs(diagonal_mean(bound_z(equal, exact, **noise))) > 1.0
    if exact_side == "reference":
        assert (
            diagonal_mean(
                bound_z(ma.fit_alignment(reference, sensor, method="lstsq"), exact, **noise)
            )
            < -2.5
        )


@pytest.mark.parametrize("model", ["linear", "affine"])
def test_the_reverse_regression_is_exact_on_exact_data_and_the_limit_of_tls(model):
    offset = np.array([300.0, -150.0, 60.0]) if model == "affine" else None
    sim = ma.simulate(500, misalignment=MATRIX, offset=offset, rng=10)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model=model, noise_ratio=math.inf)
    np.testing.assert_allclose(fit.matrix, MATRIX, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fit.offset, sim.truth.offset, rtol=0, atol=1e-7)
    rng = np.random.default_rng([SEED, 11])
    _, reference, sensor = turning(20_000, reference_noise=5.0, sensor_noise=500.0, rng=rng)
    moments = accumulate(alignment_moments(model, "tls"), reference, sensor)
    reverse = solve_reverse_regression(moments.linear)
    # TLS at ratio κ approaches it as 1/κ² of the difference from least squares.
    near = solve_total_least_squares(moments.linear, noise_ratio=1e4)
    spread = np.abs(reverse - moments.linear.solution()).max()
    np.testing.assert_allclose(near, reverse, rtol=0, atol=1e-6 * spread + 1e-12)


# --- The record: result, summary, JSON, command line ----------------------------------------


def test_lstsq_and_the_paper_record_their_noise_model():
    sim = ma.simulate(300, noise=1.0, rng=12)
    lstsq = ma.fit_alignment(sim.reference, sim.sensor, method="lstsq")
    assert (lstsq.noise_model, lstsq.noise_ratio) == ("sensor exact", 0.0)
    paper = ma.fit_alignment(sim.reference, sim.sensor, method="quadratic")
    assert (paper.noise_model, paper.noise_ratio) == (None, None)
    declared = ma.fit_alignment(sim.reference, sim.sensor, noise_ratio=2.5)
    assert (declared.noise_model, declared.noise_ratio) == ("declared", 2.5)
    assert set(NOISE_MODELS) >= {lstsq.noise_model, declared.noise_model}
    assert "noise model: errors in variables, sensor ÷ reference noise 2.5, declared" in (
        alignment_summary(declared)
    )
    assert "noise model: least squares" in alignment_summary(lstsq)


@pytest.mark.parametrize("ratio", [math.inf, 0.0, 0.37])
def test_noise_fields_round_trip_through_json(ratio):
    sim = ma.simulate(300, noise=1.0, rng=13)
    fit = ma.fit_alignment(sim.reference, sim.sensor, noise_ratio=ratio)
    document = json.loads(fit.to_json())
    assert document["noise_ratio"] == ("inf" if math.isinf(ratio) else ratio)
    back = ma.Alignment.from_json(fit.to_json())
    assert (back.noise_ratio, back.noise_model) == (fit.noise_ratio, fit.noise_model)
    assert back == fit


def test_files_without_the_noise_fields_still_load_and_bad_ones_are_refused():
    sim = ma.simulate(300, noise=1.0, rng=14)
    document = json.loads(ma.fit_alignment(sim.reference, sim.sensor).to_json())
    for name in ("noise_ratio", "noise_model"):
        del document[name]
    old = ma.Alignment.from_json(json.dumps(document))
    assert (old.noise_ratio, old.noise_model) == (None, None)
    with pytest.raises(ValueError, match="'noise_ratio' must be >= 0"):
        ma.Alignment.from_json(json.dumps({**document, "noise_ratio": -1.0}))
    with pytest.raises(ValueError, match="'noise_model' is 'guessed'"):
        ma.Alignment.from_json(json.dumps({**document, "noise_model": "guessed"}))


def test_the_command_line_measures_by_default_and_declares_with_exact(tmp_path, capsys):
    rng = np.random.default_rng([SEED, 15])
    _, reference, sensor = turning(3000, reference_noise=0.0, sensor_noise=30.0, rng=rng)
    data = tmp_path / "pair.csv"
    write_sensors(data, {"a": reference, "b": sensor})
    out = tmp_path / "cal.json"
    base = ["fit", str(data), "--reference", "a", "--sensor", "b", "-o", str(out), "--force"]
    assert main(base) == 0
    assert "noise model: errors in variables, the reference shows no noise (measured)" in (
        capsys.readouterr().out
    )
    measured = ma.load(out)
    assert (measured.method, measured.noise_model) == ("tls", "measured")
    assert main([*base, "--exact", "reference"]) == 0
    declared = ma.load(out)
    assert (declared.noise_model, declared.noise_ratio) == ("reference exact", math.inf)
    assert "reference exact (declared)" in capsys.readouterr().out
    np.testing.assert_allclose(declared.matrix, measured.matrix, rtol=0, atol=1e-12)
    assert main([*base, "--exact", "sensor", "--method", "lstsq"]) == 2
    assert "`--exact` is the errors-in-variables assumption of --method tls" in (
        capsys.readouterr().err
    )


def test_the_method_help_names_every_choice_and_the_default(capsys):
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for choice in ("tls:", "lstsq:", "quadratic:", "(default: tls)", "--exact {sensor,reference}"):
        assert choice in text
