"""Rotations chained with their errors, and two estimates compared (magalign.estimators.chain).

The propagated covariances are checked against Monte Carlo: rotations drawn with Euler-angle
errors of the stated covariances (seeded), chained or compared, and the spread of the result
measured. For errors of a few tenths of a degree the first-order covariance holds to well
under the Monte Carlo's own error, so the test's tolerance is that error (the sample
covariance of M draws has a relative standard error of about sqrt(2 / M) on its diagonal).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

import magalign as ma
from magalign.estimators.chain import (
    RotationEstimate,
    as_rotation_estimate,
    chain_rotations,
    rotation_difference,
)

DRAWS = 4000


def random_covariance(rng: np.random.Generator, scale_deg: float) -> np.ndarray:
    """A random positive-definite covariance of Euler angles, standard errors about scale_deg."""
    factor = rng.normal(size=(3, 3))
    covariance = factor @ factor.T + 0.5 * np.eye(3)
    covariance *= np.radians(scale_deg) ** 2 / np.mean(np.diag(covariance))
    return covariance


def draw(rng: np.random.Generator, angles: np.ndarray, covariance: np.ndarray, n: int):
    """n rotation matrices whose Euler angles are Gaussian about angles (rad)."""
    samples = rng.multivariate_normal(angles, covariance, size=n)
    return ma.euler_to_matrix(*samples.T)


def relative_tolerance(draws: int) -> float:
    return 5.0 * np.sqrt(2.0 / draws)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_chain_covariance_matches_monte_carlo(seed):
    rng = np.random.default_rng(seed)
    outer_angles = np.radians(rng.uniform(-150, 150, 3) * [1.0, 0.4, 1.0])
    inner_angles = np.radians(rng.uniform(-150, 150, 3) * [1.0, 0.4, 1.0])
    outer_cov = random_covariance(rng, 0.3)
    inner_cov = random_covariance(rng, 0.2)
    outer = (ma.euler_to_matrix(*outer_angles), outer_cov)
    inner = (ma.euler_to_matrix(*inner_angles), inner_cov)
    chained = chain_rotations(outer, inner)
    np.testing.assert_allclose(chained.matrix, outer[0] @ inner[0], atol=1e-12)
    products = draw(rng, outer_angles, outer_cov, DRAWS) @ draw(rng, inner_angles, inner_cov, DRAWS)
    euler = ma.matrix_to_euler(products)
    deviation = euler - chained.euler
    deviation = (deviation + np.pi) % (2 * np.pi) - np.pi
    sampled = np.cov(deviation.T)
    # Diagonal within the Monte Carlo's error; the whole matrix through its whitened form.
    np.testing.assert_allclose(
        np.diag(sampled), np.diag(chained.covariance), rtol=relative_tolerance(DRAWS)
    )
    whitening = np.linalg.inv(np.linalg.cholesky(chained.covariance))
    np.testing.assert_allclose(
        whitening @ sampled @ whitening.T, np.eye(3), atol=relative_tolerance(DRAWS)
    )
    # And the Mahalanobis distances of the draws are chi-square with 3 degrees of freedom.
    d2 = np.einsum("ni,ij,nj->n", deviation, np.linalg.inv(chained.covariance), deviation)
    assert np.mean(d2) == pytest.approx(3.0, abs=5 * np.sqrt(6.0 / DRAWS))


def test_identities():
    rng = np.random.default_rng(5)
    angles = np.radians([30.0, -20.0, 70.0])
    covariance = random_covariance(rng, 0.5)
    estimate = (ma.euler_to_matrix(*angles), covariance)
    exact = (np.eye(3), np.zeros((3, 3)))
    # An exact identity on either side changes nothing.
    for chained in (chain_rotations(estimate, exact), chain_rotations(exact, estimate)):
        np.testing.assert_allclose(chained.euler, angles, atol=1e-12)
        np.testing.assert_allclose(chained.covariance, covariance, rtol=1e-9, atol=1e-18)
    # An exact turn after the estimate keeps its turn covariance, rotated.
    turn = ma.euler_to_matrix(0.4, 0.2, -0.3)
    after = chain_rotations((turn, np.zeros((3, 3))), estimate)
    expected = turn @ RotationEstimate(*estimate).turn_covariance @ turn.T
    np.testing.assert_allclose(after.turn_covariance, expected, rtol=1e-9, atol=1e-18)
    # A rotation and its inverse: the difference of an estimate with itself is zero.
    same = rotation_difference(estimate, estimate)
    np.testing.assert_allclose(same.turn, 0.0, atol=1e-12)
    assert same.mahalanobis == pytest.approx(0.0, abs=1e-6)
    assert same.p_value == pytest.approx(1.0)
    # Near identity the difference's covariance is the sum of the two turn covariances.
    turn_cov = RotationEstimate(*estimate).turn_covariance
    np.testing.assert_allclose(same.covariance, 2 * turn_cov, rtol=1e-9)


def test_the_difference_is_chi_square_over_monte_carlo():
    rng = np.random.default_rng(9)
    truth = np.radians([100.0, 25.0, -60.0])
    first_cov = random_covariance(rng, 0.4)
    second_cov = random_covariance(rng, 0.3)
    firsts = rng.multivariate_normal(truth, first_cov, size=1000)
    seconds = rng.multivariate_normal(truth, second_cov, size=1000)
    d2 = []
    z = []
    for a, b in zip(firsts, seconds, strict=True):
        difference = rotation_difference(
            (ma.euler_to_matrix(*a), first_cov), (ma.euler_to_matrix(*b), second_cov)
        )
        d2.append(difference.mahalanobis_squared)
        z.append(difference.z_scores)
    d2 = np.asarray(d2)
    # chi-square(3): mean 3, variance 6.
    assert np.mean(d2) == pytest.approx(3.0, abs=5 * np.sqrt(6.0 / d2.size))
    assert np.mean(chi2.sf(d2, 3) < 0.05) == pytest.approx(
        0.05, abs=5 * np.sqrt(0.05 * 0.95 / 1000)
    )
    np.testing.assert_allclose(np.mean(np.square(z), axis=0), 1.0, atol=5 * np.sqrt(2.0 / 1000))


def test_a_large_difference_uses_the_exact_jacobian():
    # 60° apart: without J_l^-1 the covariance across the turn's axis would be off by a factor
    # 0.7 to 2 (measured); with it the Monte Carlo agrees within its error.
    rng = np.random.default_rng(10)
    covariance = random_covariance(rng, 0.3)
    one = np.radians([60.0, 0.0, 0.0])
    two = np.zeros(3)
    difference = rotation_difference(
        (ma.euler_to_matrix(*one), covariance), (ma.euler_to_matrix(*two), covariance)
    )
    np.testing.assert_allclose(difference.turn_degrees, [0.0, 0.0, 60.0], atol=1e-10)
    products = draw(rng, one, covariance, DRAWS) @ np.swapaxes(
        draw(rng, two, covariance, DRAWS), 1, 2
    )
    sampled = np.cov(Rotation.from_matrix(products).as_rotvec().T)
    np.testing.assert_allclose(
        np.diag(sampled), np.diag(difference.covariance), rtol=relative_tolerance(DRAWS)
    )


def test_gimbal_lock_is_refused():
    covariance = np.diag(np.radians([0.1, 0.1, 0.1]) ** 2)
    locked = ma.euler_to_matrix(0.3, np.pi / 2, 0.0)
    with pytest.raises(ValueError, match="gimbal lock"):
        as_rotation_estimate((locked, covariance))
    # Two rotations that are fine alone, whose chain is locked.
    half = ma.euler_to_matrix(0.0, np.pi / 4, 0.0)
    with pytest.raises(ValueError, match="gimbal lock") as caught:
        chain_rotations((half, covariance), (half, covariance))
    assert "\n" not in str(caught.value)


def test_fit_results_are_taken_with_their_joint_covariance():
    sim = ma.simulate_turning(3000, rate_hz=100.0, delay_samples=0.3, noise=1.0, rng=0)
    fit = ma.fit_delay(sim.reference, sim.sensor, rate_hz=100.0, model="rotation")
    estimate = as_rotation_estimate(fit)
    # The alignment's own covariance given the delay, plus the delay's share of the joint's.
    joint = fit.covariance
    share = np.outer(joint[:3, 3], joint[:3, 3]) / joint[3, 3]
    np.testing.assert_allclose(estimate.covariance, fit.alignment.covariance + share)
    # Where the residuals are white, that is the joint's block to within its own error.
    np.testing.assert_allclose(np.diag(estimate.covariance), np.diag(joint[:3, :3]), rtol=0.1)
    np.testing.assert_allclose(estimate.matrix, fit.alignment.matrix, atol=1e-12)
    alone = as_rotation_estimate(fit.alignment)
    np.testing.assert_allclose(alone.covariance, fit.alignment.covariance)
    linear = ma.fit_alignment(sim.reference, sim.sensor, model="linear")
    with pytest.raises(ValueError, match="rotation"):
        as_rotation_estimate(linear)


def test_bad_inputs_are_refused():
    covariance = np.eye(3) * 1e-6
    with pytest.raises(ValueError, match="not a rotation"):
        as_rotation_estimate((np.diag([1.0, 1.0, -1.0]), covariance))
    with pytest.raises(ValueError, match="not a rotation"):
        as_rotation_estimate((2 * np.eye(3), covariance))
    with pytest.raises(ValueError, match="symmetric"):
        as_rotation_estimate((np.eye(3), np.triu(np.ones((3, 3)))))
    with pytest.raises(ValueError, match="positive semi-definite"):
        as_rotation_estimate((np.eye(3), np.diag([1e-6, -1e-6, 1e-6])))
