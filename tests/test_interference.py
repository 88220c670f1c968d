"""Current interference as one more regressor of the alignment fit.

``reference ≈ H @ sensor + offset + k · current``: a known ``k`` is recovered from simulations
by least squares and total least squares, linear and affine, plain and robust, with a
covariance checked against the spread over seeded repetitions; the fit without a current is
the fit it was; the degenerate currents are refused; the result's JSON and ``apply`` carry it.

The covariance checks use the normalised estimation error squared of each fit,
``e^T C^-1 e`` over all its parameters (``e`` the estimate's error, ``C`` its reported
covariance), which is chi-square with ``p`` degrees of freedom where the covariance is right
(first order in noise over field, which holds to about 1e-9 here). Summed over TRIALS
independent fits it is chi-square with ``p * TRIALS`` degrees of freedom; the test fails
outside the central interval of probability ``1 - FALSE_FAILURE`` (1e-6 per test).
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from scipy import stats

import magalign as ma
from magalign.calibration.alignment import Alignment
from magalign.calibration.document import check_header
from magalign.errors import DegenerateDataError
from magalign.estimators.alignment import (
    CURRENT_EXCITATION_RATIO,
    CURRENT_WARNING_RATIO,
    alignment_moments,
    fit_alignment_robust,
    fit_alignment_source,
    solve_alignment,
)
from magalign.reductions.engine import reduce
from magalign.reductions.sources import ArraySource

SEED = 20_261_216
TRIALS = 30
N = 2_000
NOISE_NT = 2.0
# The field a drone's power wires add at a compass, nT per ampere (tens of nT at 40 A on a
# compass a few centimetres from the wires).
SENSOR_INTERFERENCE = np.array([1.5, -0.8, 2.2])
REFERENCE_INTERFERENCE = np.array([-0.3, 0.4, 0.1])
OFFSET_NT = np.array([40.0, -25.0, 12.0])
FALSE_FAILURE = 1e-6
# Two-sided normal quantile at the false-failure rate: a single estimate's error in its own
# standard errors.
Z_LIMIT = stats.norm.isf(FALSE_FAILURE / 2)  # 4.89
# Exact data are fitted to the rounding of sums of N products of 50,000 nT readings.
EXACT_ATOL = 1e-11
# The likelihood's stationarity condition on the data (as in test_eiv): tls - lstsq is
# matched to 1e-8 of itself, or to a hundred roundings of entries of order 1.
STATIONARITY_RTOL = 1e-8
ROUNDING_ATOL = 1e-14


def simulation(seed, *, n=N, model="affine"):
    offset = OFFSET_NT if model == "affine" else None
    return ma.simulate(
        n,
        noise=NOISE_NT,
        offset=offset,
        rng=seed,
        interference=SENSOR_INTERFERENCE,
        reference_interference=REFERENCE_INTERFERENCE,
    )


def truth_parameters(sim, model):
    values = [sim.truth.matrix.ravel()]
    if model == "affine":
        values.append(sim.truth.offset)
    values.append(sim.truth.interference)
    return np.concatenate(values)


def fit(sim, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.MisfitWarning)  # Table 1's matrix is no rotation
        return ma.fit_alignment(sim.reference, sim.sensor, current=sim.current, **options)


def fit_without_current(sim):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.MisfitWarning)
        return ma.fit_alignment(sim.reference, sim.sensor, model="affine", method="lstsq")


def chi_square_interval(dof):
    return stats.chi2.ppf(FALSE_FAILURE / 2, dof), stats.chi2.isf(FALSE_FAILURE / 2, dof)


@pytest.mark.parametrize("model", ["linear", "affine"])
@pytest.mark.parametrize("method", ["lstsq", "tls"])
def test_known_interference_is_recovered_with_its_stated_error(model, method):
    total, dof = 0.0, 0
    for trial in range(TRIALS):
        sim = simulation([SEED, trial], model=model)
        result = fit(sim, model=model, method=method)
        assert result.current_name == "current"
        assert result.parameter_names[-3:] == ("k1", "k2", "k3")
        error = result.parameters - truth_parameters(sim, model)
        assert result.covariance is not None
        total += float(error @ np.linalg.solve(result.covariance, error))
        dof += error.size
    low, high = chi_square_interval(dof)
    assert low < total < high, (total, dof)


def test_the_interference_is_what_the_truth_says():
    # truth.interference = reference_interference - H @ interference (the fit's k).
    sim = simulation(SEED)
    expected = REFERENCE_INTERFERENCE - sim.truth.matrix @ SENSOR_INTERFERENCE
    np.testing.assert_array_equal(sim.truth.interference, expected)
    result = fit(sim, model="affine", method="tls")
    assert result.stderr is not None
    assert np.all(np.abs(result.interference - expected) < Z_LIMIT * result.stderr[-3:])


def test_a_fit_without_the_current_is_bit_for_bit_the_unchanged_path():
    sim = ma.simulate(30_000, noise=NOISE_NT, offset=OFFSET_NT, rng=SEED)
    weights = np.random.default_rng(SEED).uniform(0.5, 1.5, 30_000)
    for model in ("linear", "affine"):
        for method in ("lstsq", "tls"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ma.MisfitWarning)
                plain = ma.fit_alignment(
                    sim.reference, sim.sensor, model=model, method=method, weights=weights
                )
                source = ArraySource({"reference": sim.reference, "sensor": sim.sensor}, weights)
                from_chunk = alignment_moments(model, method)
                moments = reduce(
                    lambda chunk, **hints: from_chunk(
                        chunk["reference"], chunk["sensor"], chunk.weights, **hints
                    ),
                    source,
                )
                direct = solve_alignment(moments, model=model, method=method)
            np.testing.assert_array_equal(plain.parameters, direct.parameters)
            np.testing.assert_array_equal(plain.covariance, direct.covariance)
            np.testing.assert_array_equal(plain.residual_rms, direct.residual_rms)
            assert plain.current_name is None
            np.testing.assert_array_equal(plain.interference, np.zeros(3))
            assert plain.parameter_names == ma.PARAMETER_NAMES[model]


def test_an_interference_left_out_moves_the_offset_not_the_matrix_much():
    # Without the current the interference's mean is taken as offset; with it, the offset
    # is the true one.
    sim = simulation(SEED + 1, n=20_000)
    with_current = fit(sim, model="affine", method="lstsq")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.MisfitWarning)
        without = ma.fit_alignment(sim.reference, sim.sensor, model="affine", method="lstsq")
    assert with_current.stderr is not None
    offset_error = np.abs(with_current.offset - OFFSET_NT)
    assert np.all(offset_error < Z_LIMIT * with_current.stderr[9:12])
    mean_current = float(np.mean(sim.current))
    shifted = OFFSET_NT + mean_current * sim.truth.interference
    assert np.allclose(without.offset, shifted, atol=0.05 * np.abs(shifted).max())


def test_the_robust_fit_recovers_the_interference_through_spikes():
    sim = simulation(SEED + 2, n=5_000)
    reference = sim.reference.copy()
    spiky = np.random.default_rng(SEED).choice(5_000, size=100, replace=False)
    reference[spiky] += 5_000.0  # 10 % of the field on 2 % of the rows
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        robust = fit_alignment_robust(
            reference, sim.sensor, model="affine", method="tls", loss="tukey", current=sim.current
        )
    result = robust.result
    assert result.loss == "tukey"
    assert result.current_name == "current"
    assert result.stderr is not None
    error = np.abs(result.interference - sim.truth.interference)
    assert np.all(error < Z_LIMIT * result.stderr[-3:])
    assert robust.outliers is not None
    assert set(np.flatnonzero(robust.outliers)) >= set(spiky)


def test_a_file_like_source_gives_the_array_fit_to_rounding():
    sim = simulation(SEED + 3, n=50_000)
    arrays = {"reference": sim.reference, "sensor": sim.sensor, "current": sim.current}
    whole = fit(sim, model="affine", method="tls")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.MisfitWarning)
        chunked = fit_alignment_source(
            ArraySource(arrays), model="affine", method="tls", current=True, chunk_rows=3_001
        )
    assert whole.stderr is not None
    # Chunks merge by moving anchors: the same estimate to a millionth of its error.
    assert np.all(np.abs(chunked.parameters - whole.parameters) < 1e-6 * whole.stderr)


def test_correlated_residuals_give_the_jackknife_over_every_parameter():
    sim = simulation(SEED + 4, n=40_000)
    drift = np.cumsum(np.random.default_rng(SEED).normal(0.0, 0.5, (40_000, 3)), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = ma.fit_alignment(
            sim.reference + drift, sim.sensor, model="affine", method="lstsq", current=sim.current
        )
    assert result.covariance_kind.startswith("jackknife")
    assert result.covariance is not None
    assert result.covariance.shape == (15, 15)


@pytest.mark.parametrize("model", ["linear", "affine"])
def test_a_current_that_does_not_vary_is_refused(model):
    sim = simulation(SEED, model=model)
    constant = np.full(N, 12.0)
    with pytest.raises(DegenerateDataError, match=r"current 'current' does not vary"):
        ma.fit_alignment(sim.reference, sim.sensor, model=model, current=constant)
    with pytest.raises(DegenerateDataError, match=r"does not vary"):
        ma.fit_alignment(sim.reference, sim.sensor, model=model, current=np.zeros(N))


@pytest.mark.parametrize("model", ["linear", "affine"])
def test_a_current_in_step_with_the_field_is_refused(model):
    sim = simulation(SEED, model=model)
    in_step = 0.01 * sim.sensor[:, 0] + (20.0 if model == "affine" else 0.0)
    with pytest.raises(DegenerateDataError, match=r"current 'throttle' varies in step"):
        ma.fit_alignment(
            sim.reference, sim.sensor, model=model, current=in_step, current_name="throttle"
        )


def test_a_current_barely_apart_from_the_field_is_still_fitted():
    # Just above the refusal's floor the current is separable, with a large error.
    sim = simulation(SEED)
    spread = 0.01 * sim.sensor[:, 0]
    independent = np.random.default_rng(SEED).normal(0.0, 1.0, N)
    independent *= 30.0 * CURRENT_EXCITATION_RATIO * np.std(spread) / np.std(independent)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fitted = ma.fit_alignment(
            sim.reference, sim.sensor, model="affine", current=spread + independent
        )
    assert fitted.current_name == "current"


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"model": "rotation"}, r"model='linear' or 'affine', not model='rotation'; use model="),
        ({"method": "quadratic"}, r"not the paper's method; use method='tls'"),
    ],
)
def test_models_without_interference_refuse_a_current(options, message):
    sim = simulation(SEED)
    with pytest.raises(ValueError, match=message):
        ma.fit_alignment(sim.reference, sim.sensor, current=sim.current, **options)


def test_a_current_of_the_wrong_shape_is_refused():
    sim = simulation(SEED)
    with pytest.raises(ValueError, match=r"Expected `current` to have shape \(2000,\)"):
        ma.fit_alignment(sim.reference, sim.sensor, current=sim.current[:-1])
    bad = sim.current.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="current"):
        ma.fit_alignment(sim.reference, sim.sensor, current=bad)


def test_json_round_trip_keeps_the_interference():
    result = fit(simulation(SEED), model="affine", method="tls", current_name="CURR.Curr")
    back = Alignment.from_json(result.to_json())
    np.testing.assert_array_equal(back.interference, result.interference)
    np.testing.assert_array_equal(back.covariance, result.covariance)
    assert back.current_name == "CURR.Curr"
    assert back.current_peak == result.current_peak
    assert back.parameter_names == (*ma.PARAMETER_NAMES["affine"], "k1", "k2", "k3")


def test_older_files_load_without_the_interference():
    result = fit(simulation(SEED), model="affine", method="lstsq")
    document = json.loads(result.to_json())
    for name in ("current_name", "interference", "current_peak"):
        document.pop(name)
    document["format_version"] = 1  # as written before the interference existed
    document["parameter_names"] = list(ma.PARAMETER_NAMES["affine"])
    document["covariance"] = np.asarray(document["covariance"])[:12, :12].tolist()
    old = Alignment.from_dict(document)
    assert old.current_name is None
    np.testing.assert_array_equal(old.interference, np.zeros(3))


def test_interference_names_without_a_current_are_refused():
    result = fit(simulation(SEED), model="affine", method="lstsq")
    document = json.loads(result.to_json())
    document["current_name"] = None
    with pytest.raises(ValueError, match=r"'current_name' is null or absent, but the interf"):
        Alignment.from_dict(document)
    document["interference"] = None
    document["current_peak"] = None
    with pytest.raises(ValueError, match=r"'parameter_names' is .*; model 'affine' has"):
        Alignment.from_dict(document)


def test_an_alignment_with_an_interference_is_format_version_2(tmp_path):
    result = fit(simulation(SEED), model="affine", method="lstsq", current_name="CURR.Curr")
    plain = fit_without_current(simulation(SEED))
    assert result.format_version == 2
    assert plain.format_version == 1
    for calibration in (result, plain):
        path = tmp_path / f"version-{calibration.format_version}.json"
        ma.save(calibration, path)
        assert ma.load(path) == calibration
    document = json.loads(result.to_json())
    assert document["format_version"] == 2
    assert Alignment.from_json(result.to_json()) == result
    # Without a current the document is the one written before the interference existed:
    # version 1, and none of the fields version 2 adds.
    older = json.loads(plain.to_json())
    assert older["format_version"] == 1
    assert not {"current_name", "interference", "current_peak"} & set(older)
    assert Alignment.from_json(plain.to_json()) == plain


def test_an_older_magalign_refuses_an_alignment_with_an_interference():
    result = fit(simulation(SEED), model="affine", method="lstsq")
    document = json.loads(result.to_json())
    # A magalign that reads version 1 only: it would ignore the interference's fields.
    with pytest.raises(ValueError, match=r"reads 'alignment' version 1: upgrade magalign or refit"):
        check_header(document, versions=(1,))
    # Version 1 with the interference (edited, or not magalign's) is refused, naming the fix.
    document["format_version"] = 1
    with pytest.raises(ValueError, match=r"format_version 1 but gives 'current_name'.*set forma"):
        Alignment.from_dict(document)


def test_a_version_2_alignment_without_an_interference_is_refused():
    plain = fit_without_current(simulation(SEED))
    document = json.loads(plain.to_json())
    document["format_version"] = 2
    with pytest.raises(ValueError, match=r"format_version 2 but gives none of 'current_name'"):
        Alignment.from_dict(document)
    # Nulls are no interference either.
    document.update(current_name=None, interference=None, current_peak=None)
    with pytest.raises(ValueError, match=r"format_version 2 but gives none of"):
        Alignment.from_dict(document)


def test_apply_adds_the_interference_and_needs_the_current():
    sim = simulation(SEED)
    result = fit(sim, model="affine", method="tls")
    corrected = result.apply(sim.sensor, current=sim.current)
    # What is left is the noise of both sensors: a few times NOISE_NT per axis.
    residual = np.sqrt(np.mean((corrected - sim.reference) ** 2, axis=0))
    np.testing.assert_allclose(residual, result.residual_rms, rtol=1e-9)
    in_microtesla = result.apply(sim.sensor / 1000.0, unit="uT", current=sim.current)
    np.testing.assert_allclose(in_microtesla * 1000.0, corrected, rtol=1e-12, atol=1e-9)
    with pytest.raises(ValueError, match=r"corrects the interference of the current 'current'"):
        result.apply(sim.sensor)
    with pytest.raises(ValueError, match=r"Expected `current` to have shape \(2000,\)"):
        result.apply(sim.sensor, current=sim.current[:10])
    one = result.apply(sim.sensor[0], current=sim.current[0])
    np.testing.assert_allclose(one, corrected[0], rtol=1e-14)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.MisfitWarning)
        plain = ma.fit_alignment(sim.reference, sim.sensor, model="affine")
    with pytest.raises(ValueError, match=r"fitted without a current, so `current` has nothing"):
        plain.apply(sim.sensor, current=sim.current)


def test_the_summary_gives_each_coefficient_and_the_largest_effect():
    sim = simulation(SEED)
    result = fit(sim, model="affine", method="tls", current_name="current")
    text = result.summary()
    assert "current interference ('current', nT per unit of it): k1 " in text
    assert text.count(" ± ") >= 3
    peak = float(np.max(np.abs(sim.current)))
    assert result.current_peak == peak
    assert f"at the largest current seen ({peak:.4g})" in text
    plain_text = ma.fit_alignment(sim.reference, sim.sensor, model="affine").summary()
    assert "interference" not in plain_text


def test_simulate_keeps_its_readings_without_a_current():
    plain = ma.simulate(500, noise=NOISE_NT, rng=SEED)
    with_current = ma.simulate(500, noise=NOISE_NT, rng=SEED, interference=SENSOR_INTERFERENCE)
    assert plain.current is None
    assert with_current.current is not None
    shifted = with_current.sensor - np.multiply.outer(with_current.current, SENSOR_INTERFERENCE)
    np.testing.assert_allclose(shifted, plain.sensor, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(with_current.reference, plain.reference)
    with pytest.raises(ValueError, match=r"Expected `interference` to have shape \(3,\)"):
        ma.simulate(10, interference=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"Expected `current` to have shape \(10,\)"):
        ma.simulate(10, current=np.ones(9))


@pytest.mark.parametrize("method", ["lstsq", "tls"])
@pytest.mark.parametrize("model", ["linear", "affine"])
def test_exact_data_give_the_exact_interference(model, method):
    offset = OFFSET_NT if model == "affine" else None
    sim = ma.simulate(3_000, offset=offset, rng=SEED, interference=SENSOR_INTERFERENCE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = ma.fit_alignment(
            sim.reference, sim.sensor, model=model, method=method, current=sim.current
        )
    np.testing.assert_allclose(result.matrix, sim.truth.matrix, rtol=0, atol=EXACT_ATOL)
    np.testing.assert_allclose(
        result.interference, sim.truth.interference, rtol=0, atol=EXACT_ATOL * 1e3
    )


@pytest.mark.parametrize("snr", [1e2, 1e4])
def test_tls_with_a_current_is_the_stationary_point_of_the_likelihood(snr):
    # With the exact regressors x = [1, c] partialled out of s (s~), the gradient of
    # tr[(I + H Hᵀ)⁻¹ S] vanishes where tls - lstsq = S W H G~⁻¹ (estimators.tls), and the
    # exact coefficients are the least squares of r - H s on x.
    sim = ma.simulate(
        100_000, noise=50_000.0 / snr, offset=OFFSET_NT, rng=12, interference=[20.0, -10.0, 15.0]
    )
    sensor, reference, current = sim.sensor, sim.reference, sim.current
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.MisfitWarning)
        lstsq = ma.fit_alignment(reference, sensor, model="affine", method="lstsq", current=current)
        tls = ma.fit_alignment(
            reference, sensor, model="affine", method="tls", noise_ratio=1.0, current=current
        )
    h = tls.matrix
    residuals = reference - sensor @ h.T - tls.offset - np.multiply.outer(current, tls.interference)
    exact = np.column_stack([np.ones_like(current), current])
    partialled = sensor - exact @ np.linalg.lstsq(exact, sensor, rcond=None)[0]
    predicted = (
        residuals.T
        @ residuals
        @ np.linalg.inv(np.eye(3) + h @ h.T)
        @ h
        @ np.linalg.inv(partialled.T @ partialled)
    )
    difference = tls.matrix - lstsq.matrix
    atol = max(ROUNDING_ATOL, STATIONARITY_RTOL * float(np.abs(difference).max()))
    np.testing.assert_allclose(difference, predicted, rtol=0, atol=atol)
    coefficients = np.linalg.lstsq(exact, reference - sensor @ h.T, rcond=None)[0]
    np.testing.assert_allclose(coefficients[0], tls.offset, rtol=1e-12)
    np.testing.assert_allclose(coefficients[1], tls.interference, rtol=1e-12)


def test_a_start_that_does_not_determine_the_fit_moves_the_anchor():
    # The first block (8192 rows) rests in one pose while the current varies: its own solution
    # is no anchor, and the statistic must move it (reductions.linear, POOR_ANCHOR_RATIO)
    # without losing the digits of the rest.
    sim = simulation(SEED + 5, n=40_000)
    reference, sensor = sim.reference.copy(), sim.sensor.copy()
    rest = 10_000
    rng = np.random.default_rng(SEED)
    pose = sim.sensor[0] - sim.current[0] * SENSOR_INTERFERENCE
    noise = rng.normal(0.0, NOISE_NT, (rest, 3))
    sensor[:rest] = pose + noise + np.multiply.outer(sim.current[:rest], SENSOR_INTERFERENCE)
    reference[:rest] = (
        pose @ sim.truth.matrix.T
        + OFFSET_NT
        + np.multiply.outer(sim.current[:rest], REFERENCE_INTERFERENCE)
        + rng.normal(0.0, NOISE_NT, (rest, 3))
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = ma.fit_alignment(
            reference, sensor, model="affine", method="lstsq", current=sim.current
        )
    regressors = np.column_stack([sensor, np.ones(40_000), sim.current])
    direct = np.linalg.lstsq(regressors, reference, rcond=None)[0].T
    assert result.stderr is not None
    assert np.all(np.abs(result.interference - direct[:, 4]) < 1e-6 * result.stderr[-3:])
    np.testing.assert_allclose(result.matrix, direct[:, :3], rtol=0, atol=1e-12)


def test_a_current_mostly_in_step_with_the_field_is_warned_of():
    sim = simulation(SEED)
    in_step = 0.01 * sim.sensor[:, 0]
    apart = np.random.default_rng(SEED).normal(0.0, 1.0, N)
    # A part apart from the field of a third of the warning's ratio of the current's spread.
    apart *= CURRENT_WARNING_RATIO / 3.0 * np.std(in_step) / np.std(apart)
    with pytest.warns(ma.CalibrationWarning, match=r"varies mostly in step with the field"):
        result = ma.fit_alignment(
            sim.reference, sim.sensor, model="affine", method="lstsq", current=in_step + apart
        )
    assert any("poorly determined" in note for note in result.warnings)
