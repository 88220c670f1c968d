r"""Simulated recordings of a sensor pair turned in a uniform field (the paper's §3).

A pair of sensors, rigidly mounted together, is turned through ``n`` orientations drawn
uniformly over all rotations (so that the field, seen from the sensors, points in every
direction of the sphere). In the earth frame the field is one constant vector :math:`f`; in
the sensor's frame, at orientation :math:`Q_i`, it is :math:`s_i = Q_i^T f`, and the reference
sensor reads

.. math::

    r_i = H s_i + o,

the paper's Eq. 2 with an optional offset. Independent Gaussian noise of standard deviation
``noise`` is then added to every component of both sensors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import as_count, as_matrix, require_finite
from magalign.rotation import euler_to_matrix

__all__ = [
    "TABLE1_MATRIX",
    "SensorsSimulation",
    "Simulation",
    "SimulationTruth",
    "simulate",
    "simulate_sensors",
]

TABLE1_MATRIX = np.array([[0.8, 0.75, 0.55], [1.05, 0.95, 0.65], [0.3, 1.35, 0.45]])
"""The misalignment matrix of the paper's Table 1 ("True" row), a general linear map
(determinant 0.0555, not a rotation)."""

# A mid-latitude field: inclination 60°, in a north-east-down earth frame.
_DEFAULT_INCLINATION = np.deg2rad(60.0)


@dataclass(frozen=True, eq=False)
class SimulationTruth:
    """What the simulated recording was made with.

    Attributes
    ----------
    matrix : numpy.ndarray
        ``H``, shape ``(3, 3)``: ``reference = H @ sensor + offset`` before noise.
    offset : numpy.ndarray
        Shape ``(3,)``, nT.
    field : numpy.ndarray
        The uniform field in the earth frame (north, east, down), shape ``(3,)``, nT.
    noise : float
        Standard deviation of the noise added to each component of each sensor, nT.
    """

    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    field: NDArray[np.float64]
    noise: float


@dataclass(frozen=True, eq=False)
class Simulation:
    """A simulated recording.

    Attributes
    ----------
    reference : numpy.ndarray
        Readings of the reference sensor, shape ``(n, 3)``, nT.
    sensor : numpy.ndarray
        Readings of the misaligned sensor, shape ``(n, 3)``, nT.
    truth : SimulationTruth
        The parameters the readings were made with.
    """

    reference: NDArray[np.float64]
    sensor: NDArray[np.float64]
    truth: SimulationTruth


def _field_vector(field: ArrayLike) -> NDArray[np.float64]:
    value = np.asarray(field, dtype=np.float64)
    if value.shape == ():
        if not (np.isfinite(value) and value > 0.0):
            raise ValueError(f"Expected `field` to be a positive magnitude in nT, got {field!r}.")
        return float(value) * np.array(
            [np.cos(_DEFAULT_INCLINATION), 0.0, np.sin(_DEFAULT_INCLINATION)]
        )
    if value.shape != (3,):
        raise ValueError(f"Expected `field` to be a magnitude or shape (3,), got {value.shape}.")
    require_finite(value, "field")
    if not np.linalg.norm(value) > 0.0:
        raise ValueError("Expected `field` to be a non-zero vector.")
    return value


def _misalignment_matrix(misalignment: ArrayLike | None) -> NDArray[np.float64]:
    if misalignment is None:
        return TABLE1_MATRIX.copy()
    value = np.asarray(misalignment, dtype=np.float64)
    if value.shape == (3,):
        require_finite(value, "misalignment")
        return euler_to_matrix(*value)
    if value.shape == (3, 3):
        return as_matrix(value, "misalignment")
    raise ValueError(
        "Expected `misalignment` to be a (3, 3) matrix or three Euler angles "
        f"[alpha, beta, gamma] in radians, got shape {value.shape}."
    )


def random_rotations(n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` rotation matrices drawn uniformly over SO(3), shape ``(n, 3, 3)``.

    A normalised 4-vector of independent Gaussians is a uniformly distributed unit quaternion
    (Shoemake, Graphics Gems III, 1992).
    """
    w, x, y, z = rng.standard_normal((4, n))
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    rows = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def simulate(
    n: int,
    *,
    misalignment: ArrayLike | None = None,
    offset: ArrayLike | None = None,
    noise: float = 0.0,
    field: ArrayLike = 50_000.0,
    rng: int | np.random.Generator | None = None,
) -> Simulation:
    """Simulate a sensor pair turned through ``n`` orientations in a uniform field (§3).

    Parameters
    ----------
    n : int
        Number of samples (orientations).
    misalignment : array_like, optional
        ``H`` as a ``(3, 3)`` matrix, or three Euler angles ``[alpha, beta, gamma]`` in
        radians (Eq. 1). Default: the paper's Table 1 matrix, :data:`TABLE1_MATRIX`.
    offset : array_like, optional
        Offset of the reference relative to the mapped sensor, shape ``(3,)``, nT. Default 0.
    noise : float, optional
        Standard deviation of the Gaussian noise added independently to every component of
        both sensors, nT. Default 0.
    field : float or array_like, optional
        The uniform field: a magnitude in nT (then inclined 60° in the earth frame) or a
        ``(3,)`` vector in nT. Default 50,000 nT.
    rng : int or numpy.random.Generator, optional
        Seed or generator (anything :func:`numpy.random.default_rng` accepts).

    Returns
    -------
    Simulation
        ``reference`` and ``sensor`` of shape ``(n, 3)`` in nT, and the ``truth``.

    Examples
    --------
    >>> sim = simulate(3, rng=0)
    >>> sim.reference.shape, sim.truth.matrix[0, 0]
    ((3, 3), np.float64(0.8))
    """
    n = as_count(n, "n")
    matrix = _misalignment_matrix(misalignment)
    offset_vector = np.zeros(3) if offset is None else np.asarray(offset, dtype=np.float64)
    if offset_vector.shape != (3,):
        raise ValueError(f"Expected `offset` to have shape (3,), got {offset_vector.shape}.")
    require_finite(offset_vector, "offset")
    if not (np.isfinite(noise) and noise >= 0.0):
        raise ValueError(f"Expected `noise` to be a standard deviation >= 0 in nT, got {noise!r}.")
    field_vector = _field_vector(field)
    generator = np.random.default_rng(rng)

    orientations = random_rotations(n, generator)
    sensor = np.einsum("nji,j->ni", orientations, field_vector)  # s = Qᵀ f
    reference = sensor @ matrix.T + offset_vector  # Eq. 2, plus the offset
    if noise > 0.0:
        sensor = sensor + generator.normal(0.0, noise, size=sensor.shape)
        reference = reference + generator.normal(0.0, noise, size=reference.shape)
    truth = SimulationTruth(matrix, offset_vector, field_vector, float(noise))
    return Simulation(reference, sensor, truth)


@dataclass(frozen=True, eq=False)
class SensorsSimulation:
    """A simulated recording of several sensors mounted together.

    Attributes
    ----------
    readings : dict of str to numpy.ndarray
        ``"s1"``, ``"s2"``, … to readings of shape ``(n, 3)``, nT. ``"s1"`` is the reference.
    truths : dict of str to SimulationTruth
        For each other sensor, ``reference = matrix @ sensor + offset`` before noise.
    reference : str
        Name of the reference sensor.
    """

    readings: dict[str, NDArray[np.float64]]
    truths: dict[str, SimulationTruth]
    reference: str


# Without a given misalignment, each sensor is turned by up to this much about each axis: the
# mounting tolerance of an ordinary array.
_RANDOM_MISALIGNMENT_DEG = 1.0


def simulate_sensors(
    n: int,
    *,
    count: int = 2,
    misalignment: ArrayLike | None = None,
    noise: float = 0.0,
    field: ArrayLike = 50_000.0,
    rng: int | np.random.Generator | None = None,
) -> SensorsSimulation:
    """Simulate ``count`` sensors turned together through ``n`` orientations (§3, extended).

    Sensor ``"s1"`` is the reference, exact; every other sensor ``"s<k>"`` reads
    ``H_k⁻¹ @ f`` of the field ``f`` seen by the reference, so that ``s1 ≈ H_k @ s<k>``.

    Parameters
    ----------
    n : int
        Number of samples.
    count : int, optional
        Number of sensors, at least 2.
    misalignment : array_like, optional
        One ``(3, 3)`` matrix or three Euler angles (radians) for every other sensor. Default:
        independent random turns of up to 1° about each axis.
    noise : float, optional
        Standard deviation added to every component of every sensor, nT.
    field : float or array_like, optional
        As for :func:`simulate`.
    rng : int or numpy.random.Generator, optional
        Seed or generator.

    Returns
    -------
    SensorsSimulation
    """
    n = as_count(n, "n")
    count = as_count(count, "count", minimum=2)
    if not (np.isfinite(noise) and noise >= 0.0):
        raise ValueError(f"Expected `noise` to be a standard deviation >= 0 in nT, got {noise!r}.")
    field_vector = _field_vector(field)
    generator = np.random.default_rng(rng)
    orientations = random_rotations(n, generator)
    seen = np.einsum("nji,j->ni", orientations, field_vector)  # the field in the array frame
    readings = {"s1": seen + generator.normal(0.0, noise, seen.shape) if noise else seen.copy()}
    truths = {}
    for index in range(2, count + 1):
        if misalignment is None:
            angles = generator.uniform(-1.0, 1.0, 3) * np.deg2rad(_RANDOM_MISALIGNMENT_DEG)
            matrix = euler_to_matrix(*angles)
        else:
            matrix = _misalignment_matrix(misalignment)
        values = np.linalg.solve(matrix, seen.T).T  # s1 = H s  →  s = H⁻¹ s1
        if noise:
            values = values + generator.normal(0.0, noise, values.shape)
        name = f"s{index}"
        readings[name] = values
        truths[name] = SimulationTruth(matrix, np.zeros(3), field_vector, float(noise))
    return SensorsSimulation(readings, truths, "s1")
