"""The coverage figure of a fit: 1 over the sphere, small where a direction is barely seen."""

from __future__ import annotations

import numpy as np
import pytest

import magalign as ma
from magalign.estimators.excitation import DEGENERATE_EXCITATION_RATIO, WEAK_EXCITATION_RATIO

# Uniform directions give second moments F²/3 on every axis up to sampling noise of order
# 1/sqrt(N): with 5000 samples the weakest-to-strongest RMS ratio is above 0.95.
UNIFORM_MIN_RATIO = 0.95


def test_uniform_recording_has_a_ratio_near_one_and_it_is_saved(tmp_path):
    sim = ma.simulate(5000, misalignment=[0.01, 0.0, 0.0], noise=1.0, rng=1)
    fit = ma.fit_alignment(sim.reference, sim.sensor, model="rotation")
    assert UNIFORM_MIN_RATIO < fit.excitation_ratio <= 1.0
    ma.save(fit, tmp_path / "fit.json")
    assert ma.load(tmp_path / "fit.json").excitation_ratio == fit.excitation_ratio
    np.testing.assert_allclose(fit.euler_stderr_degrees, np.rad2deg(fit.stderr))


def test_weak_direction_gives_a_small_ratio_and_a_warning():
    rng = np.random.default_rng(2)
    directions = rng.standard_normal((3000, 3))
    directions[:, 2] *= 0.03  # the field barely leaves the x-y plane
    sensor = 5e4 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    reference = sensor @ ma.euler_to_matrix(0.01, 0.0, 0.0).T + rng.normal(0, 1.0, sensor.shape)
    with pytest.warns(ma.CalibrationWarning, match="Weak excitation"):
        fit = ma.fit_alignment(reference, sensor)
    assert DEGENERATE_EXCITATION_RATIO < fit.excitation_ratio < WEAK_EXCITATION_RATIO
    assert fit.euler_stderr_degrees is None  # linear model: its parameters are the matrix
