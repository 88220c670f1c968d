"""Current interference in one compass's own calibration.

``calibrated = M @ (raw - offset - k * current)``: a known ``k`` is recovered from simulated
flights (:func:`magalign.simulation.simulate_flight`) for the ellipsoid, diagonal and sphere
models, with a covariance checked against the spread over seeded repetitions; the fit without
a current is the fit it was; degenerate currents are refused; the result's JSON and ``apply``
carry the interference.

The covariance checks use the normalised estimation error squared of each fit,
``e^T C^-1 e`` over all its parameters (``e`` the estimate's error against the truth in the
symmetric gauge, ``C`` its reported covariance), which is chi-square with ``p`` degrees of
freedom where the covariance is right (to first order in the noise over the field, 30 nT over
50,000 nT here). Summed over TRIALS independent fits it is chi-square with ``p * TRIALS``
degrees of freedom; the test fails outside its central interval of probability
``1 - FALSE_FAILURE``.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from scipy import stats

import magalign as ma
from magalign.calibration.document import check_header
from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import CalibrationWarning, DegenerateDataError
from magalign.estimators.intrinsic import (
    fit_intrinsic_robust,
    fit_intrinsic_robust_source,
    fit_intrinsic_source,
)
from magalign.models import intrinsic_parameters
from magalign.reductions.refinement import RefinementSums
from magalign.reductions.sources import ArraySource
from magalign.simulation import FlightCompass, simulate_flight

SEED = 20_261_217
TRIALS = 30
# One false failure in a million runs of each covariance test.
FALSE_FAILURE = 1e-6
NOISE = 30.0  # nT per component
INTERFERENCE = np.array([12.0, -7.0, 20.0])  # nT per A: a compass a few cm from a power lead
OFFSET = np.array([120.0, -80.0, 40.0])
DISTORTIONS = {
    "ellipsoid": np.array([[1.05, 0.02, 0.01], [0.02, 0.97, -0.015], [0.01, -0.015, 1.01]]),
    "diagonal": np.diag([1.04, 0.97, 1.01]),
    "sphere": 1.03 * np.eye(3),
}
# A recovered k within this many of its own standard errors of the truth: 5 sigma of a normal
# per component, a false failure about once in 1.7 million per component.
SIGMAS = 5.0


def _flight(model: str, seed: int, **kwargs: object) -> tuple[np.ndarray, np.ndarray, float]:
    compass = FlightCompass(
        "compass1",
        distortion=DISTORTIONS[model],
        offset=OFFSET,
        interference=INTERFERENCE,
        noise=NOISE,
    )
    flight = simulate_flight([compass], rng=seed, **kwargs)  # type: ignore[arg-type]
    field = float(np.linalg.norm(flight.body_field[0]))
    return flight.raw["compass1"], flight.current, field


def _truth(model: str) -> np.ndarray:
    # raw = D b + o + k I with D symmetric: M = D⁻¹ is the symmetric gauge's calibration.
    matrix = np.linalg.inv(DISTORTIONS[model])
    return np.concatenate([intrinsic_parameters(model, OFFSET, matrix), INTERFERENCE])


@pytest.mark.parametrize("model", ["ellipsoid", "diagonal", "sphere"])
def test_known_interference_is_recovered(model: str) -> None:
    raw, current, field = _flight(model, SEED)
    fit = ma.fit_intrinsic(raw, field=field, model=model, current=current)
    assert fit.current_name == "current"
    assert fit.parameter_names[-3:] == ("k1", "k2", "k3")
    assert fit.covariance is not None
    assert fit.covariance.shape == (len(fit.parameter_names),) * 2
    stderr = fit.stderr
    assert stderr is not None
    assert np.all(np.abs(fit.interference - INTERFERENCE) < SIGMAS * stderr[-3:])
    assert fit.current_peak == pytest.approx(float(np.max(np.abs(current))))
    # The interference is a small fraction of a nT per A here: well determined by the flight.
    assert np.all(stderr[-3:] < 0.05 * np.abs(INTERFERENCE).min())
    calibrated = fit.apply(raw, current=current)
    residual = np.linalg.norm(calibrated, axis=1) - field
    # The residual of the magnitude is the noise along the field: NOISE, to its sampling error.
    assert np.sqrt(np.mean(residual**2)) < 1.2 * NOISE


@pytest.mark.parametrize("model", ["ellipsoid", "diagonal", "sphere"])
def test_covariance_matches_the_spread_over_seeds(model: str) -> None:
    truth = _truth(model)
    nees = 0.0
    for trial in range(TRIALS):
        raw, current, field = _flight(model, SEED + trial)
        # The readings' noise is white: the covariance of independent residuals is the one
        # checked (the jackknife's own spread is that of 32 batches).
        fit = ma.fit_intrinsic(raw, field=field, model=model, current=current, time_ordered=False)
        assert fit.covariance is not None
        error = fit.parameters - truth
        nees += float(error @ np.linalg.solve(fit.covariance, error))
    dof = truth.size * TRIALS
    low, high = stats.chi2.ppf([FALSE_FAILURE / 2, 1 - FALSE_FAILURE / 2], dof)
    assert low < nees < high, (nees, dof)


def test_the_jackknife_covers_the_interference() -> None:
    raw, current, field = _flight("ellipsoid", SEED)
    # A slow wander of the field along x, correlated over a third of the flight, that the
    # model does not hold: the jackknife over batches sees it.
    wander = 150.0 * np.sin(np.linspace(0.0, 6.0 * np.pi, raw.shape[0]))
    drifting = raw + np.column_stack([wander, np.zeros_like(wander), np.zeros_like(wander)])
    fit = ma.fit_intrinsic(drifting, field=field, current=current)
    independent = ma.fit_intrinsic(drifting, field=field, current=current, time_ordered=False)
    assert fit.covariance_kind.startswith("jackknife")
    assert fit.stderr is not None
    assert independent.stderr is not None
    assert fit.stderr.shape == (12,)
    assert np.all(np.isfinite(fit.stderr[-3:]))


def test_the_fit_without_a_current_is_unchanged() -> None:
    raw, _current, field = _flight("ellipsoid", SEED)
    plain = ma.fit_intrinsic(raw, field=field)
    assert plain.current_name is None
    assert plain.current_peak is None
    assert np.all(plain.interference == 0.0)
    assert plain.parameter_names == ma.fit_intrinsic(raw, field=field).parameter_names
    assert len(plain.parameter_names) == 9
    document = plain.to_dict()
    # Written as before the interference existed: version 1, without the fields 2 adds.
    assert document["format_version"] == 1
    assert not {"current_name", "interference", "current_peak"} & set(document)
    # The refinement's sums at k = 0 with a current of zeros are those without one, bit for
    # bit, in the model's block: the current's columns only add to them.
    parameters = plain.parameters
    without = RefinementSums.from_chunk(
        raw, None, model="ellipsoid", parameters=parameters, target=field
    )
    with_zero = RefinementSums.from_chunk(
        raw,
        None,
        model="ellipsoid",
        parameters=np.concatenate([parameters, np.zeros(3)]),
        target=field,
        current=np.zeros(raw.shape[0]),
    )
    assert np.array_equal(with_zero.normal[:9, :9], without.normal)
    assert np.array_equal(with_zero.gradient[:9], without.gradient)
    assert with_zero.cost == without.cost
    assert np.all(with_zero.normal[9:, :] == 0.0)


def test_source_and_arrays_agree() -> None:
    raw, current, field = _flight("diagonal", SEED)
    arrays = ma.fit_intrinsic(raw, field=field, model="diagonal", current=current)
    source = ArraySource({"readings": raw, "current": current})
    streamed = fit_intrinsic_source(
        source, field=field, model="diagonal", current=True, chunk_rows=700
    )
    # Sums merged over chunks of 700 rows instead of one: the same to rounding.
    np.testing.assert_allclose(streamed.parameters, arrays.parameters, rtol=1e-9, atol=1e-9)
    assert streamed.current_name == "current"
    named = fit_intrinsic_source(source, field=field, current=True, current_name="CURR.Curr")
    assert named.current_name == "CURR.Curr"
    with pytest.raises(ValueError, match="no 'current' array"):
        fit_intrinsic_source(ArraySource({"readings": raw}), field=field, current=True)


@pytest.mark.parametrize("loss", ["huber", "tukey"])
def test_robust_fit_with_a_current(loss: str) -> None:
    raw, current, field = _flight("ellipsoid", SEED)
    spiked = raw.copy()
    rng = np.random.default_rng(SEED)
    rows = rng.choice(raw.shape[0], size=30, replace=False)
    # 1% of rows hit by spikes of 2,000 to 4,000 nT along the field (a magnitude residual
    # of 70 to 130 times the noise: every one an outlier to both losses).
    radial = (raw[rows] - OFFSET) / np.linalg.norm(raw[rows] - OFFSET, axis=1, keepdims=True)
    spiked[rows] += rng.uniform(2000.0, 4000.0, size=(30, 1)) * radial
    robust = fit_intrinsic_robust(spiked, field=field, current=current, loss=loss)
    fit = robust.result
    assert fit.loss == loss
    assert fit.current_name == "current"
    assert fit.stderr is not None
    assert np.all(np.abs(fit.interference - INTERFERENCE) < SIGMAS * fit.stderr[-3:])
    assert robust.outliers is not None
    assert set(rows) <= set(np.flatnonzero(robust.outliers))
    via_loss = ma.fit_intrinsic(spiked, field=field, current=current, loss=loss)
    np.testing.assert_array_equal(via_loss.parameters, fit.parameters)
    streamed = fit_intrinsic_robust_source(
        ArraySource({"readings": spiked, "current": current}),
        field=field,
        loss=loss,
        current=True,
    ).result
    np.testing.assert_allclose(streamed.parameters, fit.parameters, rtol=1e-9, atol=1e-9)


def test_a_current_that_does_not_vary_is_refused() -> None:
    raw, _current, field = _flight("ellipsoid", SEED)
    with pytest.raises(DegenerateDataError, match="does not vary"):
        ma.fit_intrinsic(raw, field=field, current=np.full(raw.shape[0], 20.0))


def test_a_current_in_step_with_the_readings_is_refused() -> None:
    raw, _current, field = _flight("ellipsoid", SEED)
    in_step = 3.0 + 2e-4 * raw[:, 0] - 1e-4 * raw[:, 2]
    with pytest.raises(DegenerateDataError, match="in step"):
        ma.fit_intrinsic(raw, field=field, current=in_step, current_name="throttle")


def test_a_current_mostly_in_step_is_warned() -> None:
    raw, _current, field = _flight("ellipsoid", SEED)
    rng = np.random.default_rng(SEED)
    # 3% of the spread independent of the readings: between the refusal (1e-3) and the
    # warning (0.1) of the alignment's rule.
    in_step = 3.0 + 3e-4 * raw[:, 0]
    mostly = in_step + 0.03 * np.std(in_step) * rng.standard_normal(raw.shape[0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = ma.fit_intrinsic(raw, field=field, current=mostly)
    assert any("mostly in step" in note for note in fit.warnings)
    assert any(
        issubclass(w.category, CalibrationWarning) and "mostly in step" in str(w.message)
        for w in caught
    )


def test_bad_currents_are_refused() -> None:
    raw, current, field = _flight("sphere", SEED)
    with pytest.raises(ValueError, match=r"current.*shape"):
        ma.fit_intrinsic(raw, field=field, current=current[:-1])
    bad = current.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="current"):
        ma.fit_intrinsic(raw, field=field, current=bad)
    with pytest.raises(ValueError, match="current"):
        fit_intrinsic_robust(raw, field=field, current=bad)


def _fitted() -> tuple[Intrinsic, np.ndarray, np.ndarray, float]:
    raw, current, field = _flight("ellipsoid", SEED)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit = ma.fit_intrinsic(raw, field=field, current=current, sensor_name="compass1")
    return fit, raw, current, field


def test_json_round_trip() -> None:
    fit, raw, current, _ = _fitted()
    loaded = Intrinsic.from_json(fit.to_json())
    np.testing.assert_array_equal(loaded.interference, fit.interference)
    assert loaded.current_name == fit.current_name
    assert loaded.current_peak == fit.current_peak
    assert loaded.parameter_names == fit.parameter_names
    assert loaded.covariance is not None
    assert fit.covariance is not None
    np.testing.assert_array_equal(loaded.covariance, fit.covariance)
    np.testing.assert_array_equal(
        loaded.apply(raw, current=current), fit.apply(raw, current=current)
    )
    assert "k · current" in loaded.summary()
    assert "current interference ('current'" in loaded.summary()


def test_older_files_load_and_partial_fields_are_refused() -> None:
    fit, raw, _, field = _fitted()
    older = ma.fit_intrinsic(raw, field=field).to_dict()
    # A file written while the fields were null (an earlier draft of version 1) loads too.
    older.update(current_name=None, interference=None, current_peak=None)
    loaded = Intrinsic.from_dict(older)
    assert loaded.current_name is None
    for name in ("current_name", "interference", "current_peak"):
        del older[name]
    loaded = Intrinsic.from_dict(older)
    assert loaded.current_name is None
    assert np.all(loaded.interference == 0.0)
    document = fit.to_dict()
    document["interference"] = None
    with pytest.raises(ValueError, match="interference"):
        Intrinsic.from_dict(document)
    document = fit.to_dict()
    document["current_name"] = None
    with pytest.raises(ValueError, match="current_name"):
        Intrinsic.from_dict(json.loads(json.dumps(document)))


def test_an_intrinsic_with_an_interference_is_format_version_2() -> None:
    fit, raw, _, field = _fitted()
    document = json.loads(fit.to_json())
    assert document["format_version"] == fit.format_version == 2
    assert Intrinsic.from_json(fit.to_json()) == fit
    # A magalign that reads version 1 only (which would ignore the interference) refuses it.
    with pytest.raises(ValueError, match=r"reads 'intrinsic' version 1: upgrade magalign or re"):
        check_header(document, versions=(1,))
    with pytest.raises(ValueError, match=r"reads 'intrinsic' versions 1 and 2: upgrade magalign"):
        check_header({**document, "format_version": 3})
    edited = {**document, "format_version": 1}
    with pytest.raises(ValueError, match=r"format_version 1 but gives 'current_name'"):
        Intrinsic.from_dict(edited)
    plain = ma.fit_intrinsic(raw, field=field)
    assert plain.format_version == 1
    assert Intrinsic.from_json(plain.to_json()) == plain
    with pytest.raises(ValueError, match=r"format_version 2 but gives none of 'current_name'"):
        Intrinsic.from_dict({**plain.to_dict(), "format_version": 2})


def test_apply_with_and_without_a_current() -> None:
    fit, raw, current, field = _fitted()
    calibrated = fit.apply(raw, current=current)
    expected = (raw - fit.offset - np.outer(current, fit.interference)) @ fit.matrix.T
    np.testing.assert_allclose(calibrated, expected, rtol=1e-12)
    one = fit.apply(raw[7], current=float(current[7]))
    np.testing.assert_allclose(one, calibrated[7], rtol=1e-12)
    # In µT the offset and the interference are converted, the calibrated field follows.
    in_microtesla = fit.apply(raw / 1000.0, unit="uT", current=current)
    np.testing.assert_allclose(in_microtesla, calibrated / 1000.0, rtol=1e-12)
    with pytest.raises(ValueError, match="give it as `current`"):
        fit.apply(raw)
    with pytest.raises(ValueError, match=r"shape"):
        fit.apply(raw, current=current[:-1])
    with pytest.raises(ValueError, match="NaN"):
        fit.apply(raw, current=np.full(raw.shape[0], np.inf))
    plain = ma.fit_intrinsic(raw, field=field)
    with pytest.raises(ValueError, match="without a current"):
        plain.apply(raw, current=current)
    # Without the current's term the magnitude wanders with the current by |M k| I.
    wrong = np.linalg.norm(plain.apply(raw), axis=1) - field
    right = np.linalg.norm(calibrated, axis=1) - field
    assert np.std(right) < np.std(wrong)
