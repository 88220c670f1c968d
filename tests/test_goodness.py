"""Goodness of fit in words, and excitation judged against the noise (issue: honest on real data).

- A recording that never moves is refused for every model and method, and so is one that moves
  by less than its noise (the affine model used to return ``0.01 I`` with the field as offset).
- A model that does not fit (a magnet turning with the sensor) emits ``MisfitWarning`` naming
  the residual's share of the field; a model that fits does not, and its summary figures (field,
  each sensor's noise) are recorded.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import magalign as ma
from magalign.estimators.misfit import MISFIT_FRACTION

FIELD_NT = 50_000.0
SEED = 20_261_217


def turning(n: int, rng: np.random.Generator) -> np.ndarray:
    """A field turning smoothly over the whole sphere, rows in time order, nT."""
    t = np.linspace(0.0, 1.0, n)
    polar = np.arccos(np.cos(2 * np.pi * 3.0 * t))  # sweeps 0..π three times
    azimuth = 2 * np.pi * 11.0 * t
    directions = np.stack(
        [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], axis=1
    )
    return FIELD_NT * directions @ ma.euler_to_matrix(*rng.normal(size=3)).T


CASES = [
    ("linear", "lstsq"),
    ("affine", "lstsq"),
    ("rotation", "lstsq"),
    ("linear", "tls"),
    ("affine", "tls"),
    ("rotation", "tls"),
    ("linear", "quadratic"),
]


@pytest.mark.parametrize(("model", "method"), CASES)
@pytest.mark.parametrize("noise_nt", [1.0, 500.0])
def test_a_recording_that_never_moves_is_refused(model, method, noise_nt):
    rng = np.random.default_rng(SEED)
    field = np.tile([30_000.0, -20_000.0, 34_600.0], (3000, 1))
    reference = field + rng.normal(scale=noise_nt, size=field.shape)
    sensor = field + rng.normal(scale=noise_nt, size=field.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ma.CalibrationWarning)
        with pytest.raises(ma.DegenerateDataError, match=r"does not move enough|does not excite"):
            ma.fit_alignment(reference, sensor, model=model, method=method)


def test_a_wobble_smaller_than_the_noise_is_refused():
    # The field wobbles by 0.5 nT RMS per axis about a fixed direction; the noise is 1 nT.
    rng = np.random.default_rng(SEED + 1)
    n = 4000
    field = np.array([30_000.0, -20_000.0, 34_600.0]) + 0.5 * np.sin(
        np.outer(np.arange(n) / 400.0, [1.0, 1.7, 2.3])
    ) * np.sqrt(2)
    reference = field + rng.normal(size=field.shape)
    sensor = field + rng.normal(size=field.shape)
    with pytest.raises(ma.DegenerateDataError, match="beyond their own noise"):
        ma.fit_alignment(reference, sensor, model="affine")


def test_a_real_turn_is_not_refused_and_records_its_noise():
    rng = np.random.default_rng(SEED + 2)
    field = turning(20_000, rng)
    reference = field + rng.normal(scale=10.0, size=field.shape)
    sensor = field @ ma.euler_to_matrix(0.01, 0.02, -0.01) + rng.normal(
        scale=20.0, size=field.shape
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", ma.MisfitWarning)
        fit = ma.fit_alignment(reference, sensor, model="affine")
    # The differences measure each sensor's noise to about sqrt(2 / n) ≈ 1 % at this length.
    assert fit.reference_noise == pytest.approx(10.0, rel=0.05)
    assert fit.sensor_noise == pytest.approx(20.0, rel=0.05)
    assert fit.field_rms == pytest.approx(FIELD_NT, rel=1e-3)
    again = ma.Alignment.from_json(fit.to_json())
    assert (again.field_rms, again.reference_noise, again.sensor_noise) == pytest.approx(
        (fit.field_rms, fit.reference_noise, fit.sensor_noise)
    )


@pytest.mark.parametrize("share", [0.2, 0.4])
def test_a_magnet_that_turns_with_the_sensor_is_a_misfit(share):
    rng = np.random.default_rng(SEED + 3)
    field = turning(5000, rng)
    reference = field + rng.normal(scale=5.0, size=field.shape)
    # A hard-iron offset fixed in the sensor's frame: no rotation can explain it.
    magnet = share * FIELD_NT * np.array([0.6, 0.0, 0.8])
    sensor = field + magnet + rng.normal(scale=5.0, size=field.shape)
    with pytest.warns(ma.MisfitWarning, match=r"rotation model does not fit") as caught:
        fit = ma.fit_alignment(reference, sensor, model="rotation")
    message = str(next(w.message for w in caught if issubclass(w.category, ma.MisfitWarning)))
    # The residual is the offset turned through every direction: share · field in RMS.
    percent = int(message.split("% of the field")[0].rsplit(" ", 1)[-1])
    assert percent == pytest.approx(100 * share, abs=3)
    assert "magnet" in message
    assert "affine" in message
    assert any("does not fit" in note for note in fit.warnings)
    # The affine model takes the offset: no misfit.
    with warnings.catch_warnings():
        warnings.simplefilter("error", ma.MisfitWarning)
        affine = ma.fit_alignment(reference, sensor, model="affine")
    np.testing.assert_allclose(-affine.offset, magnet, atol=5.0)


def test_the_misfit_line_is_a_tenth_of_the_field():
    rng = np.random.default_rng(SEED + 4)
    field = turning(5000, rng)
    below = 0.8 * MISFIT_FRACTION * FIELD_NT * np.array([0.0, 0.0, 1.0])
    above = 1.2 * MISFIT_FRACTION * FIELD_NT * np.array([0.0, 0.0, 1.0])
    noisy = field + rng.normal(scale=5.0, size=field.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ma.MisfitWarning)
        ma.fit_alignment(noisy, field + below, model="rotation")
    with pytest.warns(ma.MisfitWarning):
        ma.fit_alignment(noisy, field + above, model="rotation")
