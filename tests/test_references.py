"""The Reference abstraction (estimators/references.py): three references, one entry point.

Each reference's ``fit`` is the estimator it names (the same numbers), returns a
BodyAlignment of its kind, and describes itself in one line; a gyroscope without a rate or
with a model other than a rotation is refused in one line.
"""

from __future__ import annotations

import numpy as np
import pytest

import magalign as ma
from magalign.calibration.body import BodyAlignment
from magalign.estimators.references import (
    AttitudeReference,
    GyroscopeReference,
    MagnetometerReference,
    fit_to_reference,
)
from magalign.imu_simulation import simulate_imu


@pytest.fixture(scope="module")
def imu():
    return simulate_imu(4000, delay=-0.01, gyro_bias=(0.01, 0.0, -0.01), rng=11)


def test_a_magnetometer_reference_is_the_alignment_fit():
    sim = ma.simulate(3000, misalignment=ma.TABLE1_MATRIX, noise=1.0, rng=0)
    fit = fit_to_reference(sim.sensor, MagnetometerReference(sim.reference, name="s1"))
    plain = ma.fit_alignment(sim.reference, sim.sensor, reference_name="s1")
    assert isinstance(fit, BodyAlignment)
    assert fit.reference == "magnetometer"
    assert fit.alignment.reference_kind == "magnetometer"
    assert np.array_equal(fit.alignment.matrix, plain.matrix)
    assert np.array_equal(fit.covariance, plain.covariance)
    assert fit.delay_seconds is None
    assert fit.field is None
    assert "the magnetometer 's1'" in fit.summary()


def test_a_magnetometer_reference_with_a_rate_fits_the_delay(imu):
    body = ma.attitude.field_in_body(imu.attitude, imu.truth.field)
    fit = fit_to_reference(imu.magnetometer, MagnetometerReference(body), rate_hz=100.0)
    delay = ma.fit_delay(body, imu.magnetometer, rate_hz=100.0, model="linear")
    assert fit.delay_seconds == pytest.approx(delay.delay_seconds, rel=1e-12)
    assert fit.parameter_names[-1] == "delay"
    # The joint covariance's delay, in seconds.
    assert fit.delay_stderr_seconds == pytest.approx(delay.stderr_seconds, rel=1e-9)
    assert fit.alignment.delay_samples == pytest.approx(delay.delay_samples)


def test_an_attitude_reference_is_fit_to_attitude(imu):
    reference = AttitudeReference(imu.attitude, field="fit", name="q")
    fit = fit_to_reference(imu.magnetometer, reference, rate_hz=100.0)
    direct = ma.fit_to_attitude(imu.magnetometer, imu.attitude, field="fit", rate_hz=100.0)
    assert fit.reference == "attitude"
    assert np.array_equal(fit.parameters, direct.parameters)
    assert fit.alignment.reference_name == "q"
    assert (
        reference.describe() == "the attitude 'q' (wxyz, body to ENU) with the Earth's field fitted"
    )


def test_a_gyroscope_reference_is_fit_to_gyroscope(imu):
    reference = GyroscopeReference(np.rad2deg(imu.gyroscope), unit="deg/s", name="g")
    fit = fit_to_reference(imu.magnetometer, reference, rate_hz=100.0)
    direct = ma.fit_to_gyroscope(imu.magnetometer, imu.gyroscope, rate_hz=100.0)
    assert fit.reference == "gyroscope"
    assert np.allclose(fit.parameters, direct.parameters, rtol=1e-9, atol=1e-12)
    assert "deg/s, its bias fitted" in reference.describe()


@pytest.mark.parametrize(
    ("options", "needle"),
    [({}, "sampling rate"), ({"rate_hz": 100.0, "model": "linear"}, "rotation only")],
)
def test_a_gyroscope_needs_a_rate_and_a_rotation(imu, options, needle):
    with pytest.raises(ValueError, match=needle) as caught:
        fit_to_reference(imu.magnetometer, GyroscopeReference(imu.gyroscope), **options)
    assert "\n" not in str(caught.value)


def test_a_gyroscope_fit_applies_its_offset_before_the_rotation():
    offset = np.array([400.0, -250.0, 120.0])
    # body = H (m + offset'): the simulation writes m = H⁻¹(body − o_body), o_body = H o.
    imu = simulate_imu(
        4000, rng=12, offset=ma.euler_to_matrix(2.0, -1.0, 0.5, degrees=True) @ offset
    )
    fit = ma.fit_to_gyroscope(imu.magnetometer, imu.gyroscope, rate_hz=imu.rate_hz)
    assert np.allclose(fit.magnetometer_offset, -offset, atol=5.0 * 30.0)
    body = ma.attitude.field_in_body(imu.attitude, imu.truth.field)
    corrected = fit.apply(imu.magnetometer)
    plain = fit.alignment.apply(imu.magnetometer)
    # With the offset taken off, the body's field to the noise (50 nT); without, off by it.
    assert np.sqrt(np.mean(np.sum((corrected - body) ** 2, axis=1))) < 3 * 50.0
    assert np.sqrt(np.mean(np.sum((plain - body) ** 2, axis=1))) > 0.9 * np.linalg.norm(offset)
    assert np.allclose(fit.apply(imu.magnetometer / 1000.0, unit="uT"), corrected / 1000.0)
