"""The mounting rotation found from an alignment: the nearest listed rotation and the rest."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magalign import fit_alignment
from magalign.autopilots.mounting import mounting_of
from magalign.rotation import euler_to_matrix


@dataclass(frozen=True)
class Listed:
    """A listed rotation as the firmwares' lists give it (roll, pitch, yaw in degrees)."""

    code: int
    name: str
    roll: float
    pitch: float
    yaw: float

    @property
    def matrix(self) -> np.ndarray:
        # Rz(yaw) Ry(pitch) Rx(roll), body = matrix @ sensor, as both firmwares build them.
        return euler_to_matrix(*np.deg2rad([self.yaw, self.pitch, self.roll]))


LISTED = (
    Listed(0, "None", 0, 0, 0),
    Listed(2, "Yaw90", 0, 0, 90),
    Listed(4, "Yaw180", 0, 0, 180),
    Listed(6, "Yaw270", 0, 0, 270),
    Listed(8, "Roll180", 180, 0, 0),
)

FIELD_NT = np.array([20_000.0, 1_000.0, 45_000.0])
NOISE_NT = 50.0
"""Per-axis noise of a hobby compass (about 0.5 mGauss)."""


def simulated_alignment(truth: np.ndarray, rows: int, seed: int, soft: np.ndarray | None = None):
    rng = np.random.default_rng(seed)
    body = Rotation.random(rows, random_state=seed).inv().apply(FIELD_NT)
    # The compass reads raw = (truth @ soft)^-1 body: body = truth @ soft @ raw.
    forward = truth if soft is None else truth @ soft
    raw = body @ np.linalg.inv(forward).T + rng.normal(0, NOISE_NT, body.shape)
    body = body + rng.normal(0, NOISE_NT, body.shape)
    return fit_alignment(body, raw, model="affine", sensor_name="compass2")


def test_yaw_180_plus_a_turn_about_x_is_found_with_its_words() -> None:
    extra = Rotation.from_rotvec([np.deg2rad(2.3), 0, 0]).as_matrix()
    truth = extra @ LISTED[2].matrix
    soft = np.array([[1.05, 0.02, 0.0], [0.02, 0.97, 0.01], [0.0, 0.01, 1.0]])
    fit = simulated_alignment(truth, 2000, 0, soft)
    assert fit.covariance is not None
    mounting = mounting_of(
        fit.matrix,
        LISTED,
        firmware="test",
        covariance=fit.covariance[:9, :9],
        sensor_name=fit.sensor_name,
    )
    assert mounting.listed.code == 4
    stderr = mounting.rest_stderr_degrees
    assert stderr is not None
    # Within 4 standard errors of the truth, a false failure about once in 10,000 per axis.
    assert np.all(np.abs(mounting.rest_degrees - [2.3, 0, 0]) < 4 * stderr)
    assert mounting.significant
    words = re.fullmatch(
        r"compass2 is mounted yaw 180°, plus (\d+\.\d+)° ± (\d+\.\d+)° about x", mounting.verdict()
    )
    assert words is not None, mounting.verdict()
    assert abs(float(words.group(1)) - 2.3) < 4 * float(words.group(2)) + 0.001


def test_a_negative_turn_names_the_negative_axis_and_a_mixed_one_its_components() -> None:
    extra = Rotation.from_rotvec(np.deg2rad([0, 0, -5.0])).as_matrix()
    assert mounting_of(extra @ LISTED[1].matrix, LISTED, firmware="t").verdict() == (
        "the compass is mounted yaw 90°, plus 5.0° about −z"
    )
    mixed = Rotation.from_rotvec(np.deg2rad([3.0, -3.0, 1.0])).as_matrix()
    verdict = mounting_of(mixed @ LISTED[4].matrix, LISTED, firmware="t").verdict()
    assert verdict == "the compass is mounted roll 180°, plus (+3.0°, -3.0°, +1.0°) about x, y, z"


def test_the_rest_is_in_the_body_frame_applied_after_the_listed_rotation() -> None:
    extra = Rotation.from_rotvec(np.deg2rad([0, 4.0, 0])).as_matrix()
    mounting = mounting_of(extra @ LISTED[1].matrix, LISTED, firmware="t")
    np.testing.assert_allclose(mounting.rest_degrees, [0, 4.0, 0], atol=1e-9)
    # Q = E L: the listed rotation then the rest.
    rest = Rotation.from_rotvec(np.deg2rad(mounting.rest_degrees)).as_matrix()
    np.testing.assert_allclose(rest @ mounting.listed.matrix, mounting.rotation, atol=1e-12)


def test_an_exactly_listed_mounting_has_no_rest_and_a_noisy_one_no_significant_rest() -> None:
    assert mounting_of(LISTED[3].matrix * 1.2, LISTED, firmware="t").verdict() == (
        "the compass is mounted yaw 270°"
    )
    fit = simulated_alignment(LISTED[3].matrix, 1000, 1)
    assert fit.covariance is not None
    mounting = mounting_of(fit.matrix, LISTED, firmware="t", covariance=fit.covariance[:9, :9])
    assert not mounting.significant
    assert "is not significant" in mounting.verdict()


STATISTICS_RUNS = 150
SPREAD_BAND = (0.78, 1.28)
"""The standard deviation of 150 runs is known to about ±6 % (1σ); ±4σ or so is a false
failure far below one in ten thousand."""


def test_the_rest_standard_error_matches_the_spread_of_seeded_simulations() -> None:
    extra = Rotation.from_rotvec(np.deg2rad([1.0, -2.0, 0.5])).as_matrix()
    truth = extra @ LISTED[2].matrix
    soft = np.diag([1.1, 0.95, 1.0])
    rests, errors = [], []
    for run in range(STATISTICS_RUNS):
        fit = simulated_alignment(truth, 200, 100 + run, soft)
        assert fit.covariance is not None
        mounting = mounting_of(fit.matrix, LISTED, firmware="t", covariance=fit.covariance[:9, :9])
        rests.append(mounting.rest_degrees)
        errors.append(mounting.rest_stderr_degrees)
    ratio = np.std(rests, axis=0) / np.mean(errors, axis=0)
    assert np.all(ratio > SPREAD_BAND[0]), ratio
    assert np.all(ratio < SPREAD_BAND[1]), ratio


def test_a_reflection_is_refused_in_one_line() -> None:
    with pytest.raises(ValueError, match=r"reverses an axis \(a reflection\)"):
        mounting_of(np.diag([1.0, 1.0, -1.0]), LISTED, firmware="t")


@pytest.mark.parametrize("firmware", ["ardupilot", "px4"])
def test_find_mounting_uses_the_firmwares_own_list(firmware: str) -> None:
    from magalign.autopilots.mounting import find_mounting
    from magalign.autopilots.rotations import listed_rotation

    listed = listed_rotation(firmware, 10)  # roll 180°, yaw 90°: the same in both lists
    extra = Rotation.from_rotvec(np.deg2rad([0, 0, 3.0])).as_matrix()
    fit = simulated_alignment(extra @ listed.matrix, 2000, 5)
    mounting = find_mounting(fit, firmware=firmware)
    assert mounting.listed.code == 10
    assert mounting.verdict().startswith("compass2 is mounted roll 180°, yaw 90°, plus 3.0")
    assert mounting.verdict().endswith("about z")


def test_a_rotation_models_euler_covariance_gives_the_rest_its_standard_error() -> None:
    from magalign.autopilots.mounting import find_mounting

    rng = np.random.default_rng(8)
    extra = Rotation.from_rotvec(np.deg2rad([0, 1.5, 0])).as_matrix()
    body = Rotation.random(2000, random_state=8).inv().apply(FIELD_NT)
    truth = extra @ LISTED[2].matrix
    raw = body @ truth + rng.normal(0, NOISE_NT, body.shape)  # body = truth @ raw
    fit = fit_alignment(body + rng.normal(0, NOISE_NT, body.shape), raw, model="rotation",
                        sensor_name="compass2")  # fmt: skip
    mounting = find_mounting(fit, firmware="ardupilot")
    stderr = mounting.rest_stderr_degrees
    assert stderr is not None
    assert mounting.listed.code == 4
    # Within 4 standard errors of the truth (about once in 10,000 per axis by chance).
    assert np.all(np.abs(mounting.rest_degrees - [0, 1.5, 0]) < 4 * stderr)
    # The same order as the affine fit's: noise over field over √N, in degrees.
    expected = np.degrees(NOISE_NT / np.linalg.norm(FIELD_NT) / np.sqrt(2000))
    assert np.all(stderr > expected / 4)
    assert np.all(stderr < expected * 4)
