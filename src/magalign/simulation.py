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
from dataclasses import field as dataclass_field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import as_count, as_matrix, as_noise, require_finite
from magalign.rotation import euler_to_matrix, matrix_to_euler

__all__ = [
    "CONFIGURATIONS",
    "DEFAULT_CURRENT_RANGE",
    "SIMULATION_TRUTH_TYPE",
    "TABLE1_MATRIX",
    "ArraySimulation",
    "Flight",
    "FlightCompass",
    "SensorTruth",
    "SensorsSimulation",
    "Simulation",
    "SimulationTruth",
    "array_positions",
    "simulate",
    "simulate_array",
    "simulate_flight",
    "simulate_sensors",
    "simulate_turning",
    "truth_document",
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
    interference : numpy.ndarray
        ``k``, shape ``(3,)``, nT per unit of the current: what an alignment fit with the
        current recovers, ``reference = H @ sensor + offset + k · current`` before noise
        (:func:`simulate`'s ``reference_interference - H @ interference``). Zeros without a
        current.
    """

    matrix: NDArray[np.float64]
    offset: NDArray[np.float64]
    field: NDArray[np.float64]
    noise: float
    interference: NDArray[np.float64] = dataclass_field(default_factory=lambda: np.zeros(3))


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
    current : numpy.ndarray or None
        The current at each sample, shape ``(n,)``, where one was simulated; else None.
    """

    reference: NDArray[np.float64]
    sensor: NDArray[np.float64]
    truth: SimulationTruth
    current: NDArray[np.float64] | None = None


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
    current: ArrayLike | None = None,
    interference: ArrayLike | None = None,
    reference_interference: ArrayLike | None = None,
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
    current : array_like, optional
        A motor current at each sample, shape ``(n,)``, finite, in any unit (amperes, say).
        Default: none, unless an interference is given, then
        :data:`DEFAULT_CURRENT_RANGE` drawn uniformly and independently of the orientation
        (after every other draw, so that the readings of a seed are those without a current
        plus the interference).
    interference : array_like, optional
        The field the current adds to the *sensor*'s readings, in the sensor's own axes,
        shape ``(3,)``, nT per unit of the current (the wires near a drone's compass).
        Default 0.
    reference_interference : array_like, optional
        The same for the reference's readings, in its axes. Default 0. The alignment's
        interference is then ``reference_interference - H @ interference``
        (``truth.interference``).

    Returns
    -------
    Simulation
        ``reference`` and ``sensor`` of shape ``(n, 3)`` in nT, the ``truth``, and the
        ``current`` where one was simulated.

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
    noise = as_noise(noise, "noise")
    field_vector = _field_vector(field)
    generator = np.random.default_rng(rng)

    orientations = random_rotations(n, generator)
    sensor = np.einsum("nji,j->ni", orientations, field_vector)  # s = Qᵀ f
    reference = sensor @ matrix.T + offset_vector  # Eq. 2, plus the offset
    if noise > 0.0:
        sensor = sensor + generator.normal(0.0, noise, size=sensor.shape)
        reference = reference + generator.normal(0.0, noise, size=reference.shape)
    sensor_k = _interference_vector(interference, "interference")
    reference_k = _interference_vector(reference_interference, "reference_interference")
    if current is None and sensor_k is None and reference_k is None:
        truth = SimulationTruth(matrix, offset_vector, field_vector, float(noise))
        return Simulation(reference, sensor, truth)
    if current is None:
        low, high = DEFAULT_CURRENT_RANGE
        profile = generator.uniform(low, high, size=n)
    else:
        profile = np.array(current, dtype=np.float64)
        if profile.shape != (n,):
            raise ValueError(f"Expected `current` to have shape ({n},), got {profile.shape}.")
        require_finite(profile, "current")
    sensor_k = np.zeros(3) if sensor_k is None else sensor_k
    reference_k = np.zeros(3) if reference_k is None else reference_k
    # Added after the noise: the interference is a field the sensors read like any other.
    sensor = sensor + np.multiply.outer(profile, sensor_k)
    reference = reference + np.multiply.outer(profile, reference_k)
    truth = SimulationTruth(
        matrix, offset_vector, field_vector, float(noise), reference_k - matrix @ sensor_k
    )
    return Simulation(reference, sensor, truth, profile)


# The current drawn where an interference is simulated without a profile: a multicopter's
# battery current from idle to a hard climb, amperes.
DEFAULT_CURRENT_RANGE = (0.0, 40.0)


def _interference_vector(value: ArrayLike | None, name: str) -> NDArray[np.float64] | None:
    if value is None:
        return None
    vector = np.asarray(value, dtype=np.float64)
    if vector.shape != (3,):
        raise ValueError(f"Expected `{name}` to have shape (3,), got {vector.shape}.")
    require_finite(vector, name)
    return vector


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
    noise = as_noise(noise, "noise")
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


SIMULATION_TRUTH_TYPE = "simulation_truth"
"""The ``type`` of the truth document of a simulated recording (:func:`truth_document`)."""


def truth_document(simulation: SensorsSimulation, *, noise: float, seed: int) -> dict[str, Any]:
    """The truth of a simulated recording as a JSON-ready document (``magalign simulate``).

    Parameters
    ----------
    simulation : SensorsSimulation
        The simulation.
    noise : float
        Its noise, nT.
    seed : int
        Its seed.

    Returns
    -------
    dict
        ``{"type": "simulation_truth", "format_version": 1, "reference": ..., "sensors":
        {name: {"matrix", "offset", "euler_degrees"}}, ...}``. Not a calibration: ``load``
        refuses it; ``magalign info`` shows it.
    """
    first = next(iter(simulation.truths.values()))
    return {
        "type": SIMULATION_TRUTH_TYPE,
        "format_version": 1,
        "direction": "reference = matrix @ sensor + offset",
        "unit": "nT",
        "reference": simulation.reference,
        "field": first.field.tolist(),
        "noise": noise,
        "seed": seed,
        "sensors": {
            name: {
                "matrix": truth.matrix.tolist(),
                "offset": truth.offset.tolist(),
                "euler_degrees": np.rad2deg(matrix_to_euler(truth.matrix)).tolist(),
            }
            for name, truth in simulation.truths.items()
        },
    }


CONFIGURATIONS = ("line", "triangle", "square", "tetrahedron", "cross", "cube")
"""Array layouts: the paper's cross, square, triangle and right tetrahedron, a two-sensor
gradiometer line and a cube of eight."""

_DEFAULT_CONFIGURATION = {2: "line", 3: "triangle", 4: "tetrahedron", 5: "cross", 8: "cube"}
_MU0_OVER_4PI = 1e-7  # T·m/A


def array_positions(configuration: str, *, spacing: float = 0.5) -> NDArray[np.float64]:
    """Sensor positions of a layout, ``(K, 3)`` in metres, the first sensor at the origin.

    Parameters
    ----------
    configuration : str
        One of :data:`CONFIGURATIONS`.
    spacing : float, optional
        Edge or arm length, metres.
    """
    d = float(spacing)
    layouts = {
        "line": [[0, 0, 0], [d, 0, 0]],
        "triangle": [[0, 0, 0], [d, 0, 0], [d / 2, d * np.sqrt(3) / 2, 0]],
        "square": [[0, 0, 0], [d, 0, 0], [d, d, 0], [0, d, 0]],
        "tetrahedron": [[0, 0, 0], [d, 0, 0], [0, d, 0], [0, 0, d]],  # right tetrahedron
        "cross": [[0, 0, 0], [d, 0, 0], [-d, 0, 0], [0, d, 0], [0, -d, 0]],
        "cube": [[x, y, z] for z in (0, d) for y in (0, d) for x in (0, d)],
    }
    if configuration not in layouts:
        listed = ", ".join(CONFIGURATIONS)
        raise ValueError(
            f"Unknown array configuration {configuration!r}; expected one of {listed}."
        )
    return np.array(layouts[configuration], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class SensorTruth:
    """How one simulated array sensor reads the field ``b`` of the array frame (nT).

    ``raw = distortion @ misalignment.T @ b + offset + noise``.

    Attributes
    ----------
    offset : numpy.ndarray
        Hard-iron offset, ``(3,)`` nT.
    distortion : numpy.ndarray
        Gains times non-orthogonality, ``(3, 3)``.
    misalignment : numpy.ndarray
        Rotation of the sensor's nominal axes in the array frame, ``(3, 3)``.
    intrinsic_matrix : numpy.ndarray
        The symmetric calibration ``(distortion distortionᵀ)^(-1/2)``: with it,
        ``intrinsic_matrix @ (raw - offset)`` has the field's magnitude.
    alignment : numpy.ndarray
        The rotation from this sensor's intrinsically calibrated frame to the reference's.
    """

    offset: NDArray[np.float64]
    distortion: NDArray[np.float64]
    misalignment: NDArray[np.float64]
    intrinsic_matrix: NDArray[np.float64]
    alignment: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ArraySimulation:
    """A simulated raw recording of a whole array.

    Attributes
    ----------
    readings : dict of str to numpy.ndarray
        Raw readings ``(n, 3)`` of sensors ``"s1"`` … ``"sK"``, nT.
    positions : dict of str to numpy.ndarray
        Sensor positions ``(3,)``, metres.
    truth : dict of str to SensorTruth
        Per-sensor errors; ``"s1"`` is the reference.
    fields : dict of str to numpy.ndarray
        The true field at each sensor in the array frame, ``(n, 3)`` nT (equal for all
        sensors in a uniform field).
    reference : str
        The reference sensor.
    """

    readings: dict[str, NDArray[np.float64]]
    positions: dict[str, NDArray[np.float64]]
    truth: dict[str, SensorTruth]
    fields: dict[str, NDArray[np.float64]]
    reference: str


def _symmetric_inverse_root(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    values, vectors = np.linalg.eigh(matrix)
    return np.asarray((vectors / np.sqrt(values)) @ vectors.T, dtype=np.float64)


def _axes_with_nonorthogonality(angles: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rows: the sensing axes of a sensor whose y and z axes lean by small angles (radians)."""
    a, b, c = angles
    return np.array(
        [
            [1.0, 0.0, 0.0],
            [np.sin(a), np.cos(a), 0.0],
            [np.sin(b) * np.cos(c), np.sin(c), np.cos(b) * np.cos(c)],
        ]
    )


def simulate_array(
    n: int,
    *,
    sensors: int = 4,
    configuration: str | None = None,
    spacing: float = 0.5,
    offset_max: float = 500.0,
    gain_error: float = 0.02,
    nonorthogonality_deg: float = 1.0,
    misalignment_deg: float = 1.0,
    noise: float = 0.1,
    field: ArrayLike = 50_000.0,
    dipole: tuple[ArrayLike, ArrayLike] | None = None,
    rng: int | np.random.Generator | None = None,
) -> ArraySimulation:
    """Simulate an array of raw sensors, each with its own errors, turned in a uniform field.

    Sensor ``s1`` is the reference of the alignment (its nominal axes are the array frame, but
    it has offset, gain and non-orthogonality errors like every other sensor).

    Parameters
    ----------
    n : int
        Number of orientations (samples).
    sensors : int, optional
        Number of sensors ``K``.
    configuration : str, optional
        Layout (:data:`CONFIGURATIONS`); by default a line for 2, triangle for 3, right
        tetrahedron for 4, cross for 5, cube for 8 sensors.
    spacing : float, optional
        Edge length of the layout, metres.
    offset_max : float, optional
        Offsets drawn uniformly in ``±offset_max`` per axis, nT.
    gain_error : float, optional
        Gains drawn uniformly in ``1 ± gain_error``.
    nonorthogonality_deg, misalignment_deg : float, optional
        Non-orthogonality and misalignment angles drawn uniformly in ``±`` this, degrees.
    noise : float, optional
        Noise standard deviation on every raw component, nT.
    field : float or array_like, optional
        The uniform field (as for :func:`simulate`).
    dipole : (moment, position), optional
        A magnetic dipole fixed in the earth frame: moment ``(3,)`` in A·m², position ``(3,)``
        in metres from the array's centre of rotation (the first sensor), to make a gradient.
    rng : int or numpy.random.Generator, optional
        Seed or generator.

    Returns
    -------
    ArraySimulation
    """
    n = as_count(n, "n")
    sensors = as_count(sensors, "sensors", minimum=2)
    if configuration is None:
        if sensors not in _DEFAULT_CONFIGURATION:
            raise ValueError(
                f"No default layout for {sensors} sensors; give `configuration` "
                f"(one of {', '.join(CONFIGURATIONS)})."
            )
        configuration = _DEFAULT_CONFIGURATION[sensors]
    layout = array_positions(configuration, spacing=spacing)
    if len(layout) != sensors:
        raise ValueError(f"The {configuration!r} layout has {len(layout)} sensors, not {sensors}.")
    field_vector = _field_vector(field)
    generator = np.random.default_rng(rng)
    orientations = random_rotations(n, generator)
    uniform = np.einsum("nji,j->ni", orientations, field_vector)  # Qᵀ f, the array frame
    names = [f"s{index}" for index in range(1, sensors + 1)]
    positions = dict(zip(names, layout, strict=True))
    fields = {}
    for name, position in positions.items():
        seen = uniform
        if dipole is not None:
            moment, source = (np.asarray(value, dtype=np.float64) for value in dipole)
            where = np.einsum("nij,j->ni", orientations, position)  # sensor in the earth frame
            offset_vector = where - source
            distance = np.linalg.norm(offset_vector, axis=1, keepdims=True)
            unit = offset_vector / distance
            earth = (
                _MU0_OVER_4PI
                * (3.0 * (unit @ moment)[:, None] * unit - moment)
                / distance**3
                * 1e9  # T → nT
            )
            seen = uniform + np.einsum("nji,nj->ni", orientations, earth)
        fields[name] = seen
    readings, truth = {}, {}
    for index, name in enumerate(names):
        offset = generator.uniform(-offset_max, offset_max, 3)
        gains = 1.0 + generator.uniform(-gain_error, gain_error, 3)
        lean = np.deg2rad(generator.uniform(-nonorthogonality_deg, nonorthogonality_deg, 3))
        distortion = gains[:, None] * _axes_with_nonorthogonality(lean)
        if index == 0:
            misalignment = np.eye(3)
        else:
            angles = np.deg2rad(generator.uniform(-misalignment_deg, misalignment_deg, 3))
            misalignment = euler_to_matrix(*angles)
        raw = fields[name] @ (distortion @ misalignment.T).T + offset
        if noise > 0.0:
            raw = raw + generator.normal(0.0, noise, raw.shape)
        intrinsic = _symmetric_inverse_root(distortion @ distortion.T)
        readings[name] = raw
        truth[name] = SensorTruth(offset, distortion, misalignment, intrinsic, np.eye(3))
    # The alignment of each calibrated sensor to the calibrated reference: W_ref R_k W_kᵀ with
    # W = intrinsic_matrix @ distortion (a rotation).
    reference_turn = truth["s1"].intrinsic_matrix @ truth["s1"].distortion
    for name in names:
        own = truth[name]
        turn = own.intrinsic_matrix @ own.distortion
        alignment = reference_turn @ own.misalignment @ turn.T
        truth[name] = SensorTruth(
            own.offset, own.distortion, own.misalignment, own.intrinsic_matrix, alignment
        )
    return ArraySimulation(readings, positions, truth, fields, "s1")


# The turning axis of simulate_turning leans this far from the sensor's z axis, about which it
# precesses: the larger the lean, the more the axis changes direction in the sensor frame (which
# tells a delay from a constant misalignment) and the wider the field's directions spread.
_TURN_AXIS_LEAN = np.deg2rad(70.0)


def simulate_turning(
    n: int,
    *,
    rate_hz: float = 100.0,
    turn_rate_deg_s: float = 30.0,
    precession_deg_s: float = 10.0,
    delay_samples: float = 0.0,
    misalignment: ArrayLike | None = None,
    noise: float = 0.0,
    field: ArrayLike = 50_000.0,
    rng: int | np.random.Generator | None = None,
) -> Simulation:
    r"""Simulate a sensor pair turning smoothly, the sensor sampled later than the reference.

    The pair turns at a constant rate :math:`\omega` about an axis that leans 70° from the
    sensor's z axis and precesses about it at :math:`\Omega`: the angular velocity in the sensor
    frame is :math:`\omega_b(t) = R_z(\Omega t)\, c` with
    :math:`c = \omega\,(\sin 70°, 0, \cos 70°)`. Its orientation then has the closed form
    :math:`Q(t) = Q_0 \exp(t [c + \Omega e_z]_\times) R_z(-\Omega t)` (it satisfies
    :math:`Q^T \dot Q = [\omega_b]_\times`), and the field seen by the sensor is

    .. math::

        s(t) = Q(t)^T f = |f|\, R_z(\Omega t) \exp(-t [c + \Omega e_z]_\times)\, e_y ,

    with :math:`Q_0` chosen so that :math:`Q_0^T f = |f| e_y`, perpendicular to
    :math:`c + \Omega e_z`: the field sweeps a great circle that the precession turns about z.
    The reference reads :math:`r_i = H s(t_i)` at :math:`t_i = i / f_s` (Eq. 2) and the sensor
    :math:`s(t_i + d)` with :math:`d` = ``delay_samples`` / ``rate_hz``; Gaussian noise of
    standard deviation ``noise`` is then added to every component of both. Rows are stored
    side by side as if taken together, so that a delay makes the turning pair look misaligned.

    With ``precession_deg_s=0`` the axis is fixed and a delay is indistinguishable from a
    constant rotation (:math:`s(t + d) = \exp(-d [\omega_b]_\times) s(t)`).

    Parameters
    ----------
    n : int
        Number of samples.
    rate_hz : float, optional
        Sampling rate of both sensors, Hz.
    turn_rate_deg_s : float, optional
        Turning rate :math:`\omega`, degrees per second, > 0.
    precession_deg_s : float, optional
        Precession rate :math:`\Omega` of the turning axis about the sensor's z axis, degrees
        per second, >= 0.
    delay_samples : float, optional
        How much later than the reference's the sensor's sampling instants are, in samples
        (any sign, fractions allowed): sensor row ``i`` is taken at ``(i + delay_samples) /
        rate_hz`` seconds, reference row ``i`` at ``i / rate_hz``.
    misalignment : array_like, optional
        ``H`` as a ``(3, 3)`` matrix, or three Euler angles ``[alpha, beta, gamma]`` in
        radians (Eq. 1). Default: none (the identity), unlike :func:`simulate`.
    noise : float, optional
        Standard deviation of the Gaussian noise on every component of both sensors, nT.
    field : float or array_like, optional
        The field's magnitude in nT, or a ``(3,)`` vector in nT of which the magnitude is used
        (it is recorded in the truth). Default 50,000 nT.
    rng : int or numpy.random.Generator, optional
        Seed or generator of the noise (the motion is deterministic).

    Returns
    -------
    Simulation
        ``reference`` and ``sensor``, shape ``(n, 3)`` in nT, row ``i`` of each taken at the
        instants above; the ``truth`` has the misalignment (the delay is the argument).

    Examples
    --------
    >>> sim = simulate_turning(1000, delay_samples=0.3, noise=1.0, rng=0)
    >>> sim.reference.shape
    (1000, 3)
    """
    n = as_count(n, "n")
    for value, name, what in (
        (rate_hz, "rate_hz", "a sampling rate > 0 in Hz"),
        (turn_rate_deg_s, "turn_rate_deg_s", "a turning rate > 0 in degrees per second"),
    ):
        if not (np.isfinite(value) and value > 0.0):
            raise ValueError(f"Expected `{name}` to be {what}, got {value!r}.")
    if not (np.isfinite(precession_deg_s) and precession_deg_s >= 0.0):
        raise ValueError(
            "Expected `precession_deg_s` to be a precession rate >= 0 in degrees per second, "
            f"got {precession_deg_s!r}."
        )
    if not np.isfinite(delay_samples):
        raise ValueError(f"Expected `delay_samples` to be finite, got {delay_samples!r}.")
    noise = as_noise(noise, "noise")
    matrix = np.eye(3) if misalignment is None else _misalignment_matrix(misalignment)
    field_vector = _field_vector(field)
    generator = np.random.default_rng(rng)

    turn = np.deg2rad(float(turn_rate_deg_s))
    precession = np.deg2rad(float(precession_deg_s))
    spin = turn * np.array([np.sin(_TURN_AXIS_LEAN), 0.0, np.cos(_TURN_AXIS_LEAN)])
    spin[2] += precession  # c + Ω e_z, in the x-z plane and so perpendicular to e_y
    spin_rate = float(np.linalg.norm(spin))
    axis = spin / spin_rate
    start = np.array([0.0, 1.0, 0.0])
    across = np.cross(axis, start)
    magnitude = float(np.linalg.norm(field_vector))

    def seen(time: NDArray[np.float64]) -> NDArray[np.float64]:
        # exp(-t [c + Ω e_z]×) e_y by Rodrigues' formula (e_y ⊥ the axis), then R_z(Ω t).
        angle = spin_rate * time[:, None]
        circle = np.cos(angle) * start - np.sin(angle) * across
        phase = precession * time
        cos_phase, sin_phase = np.cos(phase), np.sin(phase)
        return magnitude * np.stack(
            [
                cos_phase * circle[:, 0] - sin_phase * circle[:, 1],
                sin_phase * circle[:, 0] + cos_phase * circle[:, 1],
                circle[:, 2],
            ],
            axis=1,
        )

    instants = np.arange(n, dtype=np.float64) / float(rate_hz)
    reference = seen(instants) @ matrix.T  # Eq. 2 at the reference's instants
    sensor = seen(instants + float(delay_samples) / float(rate_hz))
    if noise > 0.0:
        sensor = sensor + generator.normal(0.0, noise, size=sensor.shape)
        reference = reference + generator.normal(0.0, noise, size=reference.shape)
    truth = SimulationTruth(matrix, np.zeros(3), field_vector, float(noise))
    return Simulation(reference, sensor, truth)


@dataclass(frozen=True, eq=False)
class FlightCompass:
    r"""The truth of one compass on a drone: what :func:`simulate_flight` makes it read.

    A compass mounted with the rotation ``mounting`` (body from sensor,
    :math:`v_{body} = M v_{sensor}`, as the autopilots rotate a reading) reads

    .. math::

        raw = D M^T b + o + k\, I + noise,

    with :math:`b` the field in the body frame and :math:`I` the motors' current.

    Attributes
    ----------
    name : str
        The compass's name (``compass1``, ``mag0``...).
    mounting : numpy.ndarray
        :math:`M`, shape ``(3, 3)``, a rotation: body from sensor.
    distortion : numpy.ndarray
        :math:`D`, shape ``(3, 3)``: gains, soft iron and non-orthogonality, in the sensor frame.
    offset : numpy.ndarray
        :math:`o`, shape ``(3,)``, nT: hard iron and the sensor's own offset.
    interference : numpy.ndarray
        :math:`k`, shape ``(3,)``, nT per A: the field the motors' current makes at the sensor.
    noise : float
        Standard deviation of the Gaussian noise on each component, nT.
    """

    name: str
    mounting: NDArray[np.float64] = dataclass_field(default_factory=lambda: np.eye(3))
    distortion: NDArray[np.float64] = dataclass_field(default_factory=lambda: np.eye(3))
    offset: NDArray[np.float64] = dataclass_field(default_factory=lambda: np.zeros(3))
    interference: NDArray[np.float64] = dataclass_field(default_factory=lambda: np.zeros(3))
    noise: float = 30.0

    def read(
        self,
        body_field: NDArray[np.float64],
        current: NDArray[np.float64],
        rng: np.random.Generator,
    ) -> NDArray[np.float64]:
        """Raw readings ``(N, 3)`` nT of the body field ``(N, 3)`` nT at the current ``(N,)`` A."""
        clean = body_field @ (self.distortion @ self.mounting.T).T + self.offset
        clean = clean + current[:, None] * self.interference
        return np.asarray(clean + rng.normal(0.0, self.noise, size=clean.shape), dtype=np.float64)

    def body_from_raw(
        self, raw: NDArray[np.float64], current: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The body field ``(N, 3)``, nT, that the true calibration gives from raw readings."""
        corrected = raw - self.offset - current[:, None] * self.interference
        return np.asarray(
            corrected @ np.linalg.inv(self.distortion).T @ self.mounting.T, dtype=np.float64
        )


@dataclass(frozen=True, eq=False)
class Flight:
    """A simulated flight (:func:`simulate_flight`).

    Attributes
    ----------
    time : numpy.ndarray
        Shape ``(N,)``, seconds from 0.
    attitude : scipy.spatial.transform.Rotation
        ``N`` rotations, earth (north, east, down) from body.
    current : numpy.ndarray
        The motors' current, shape ``(N,)``, A.
    throttle : numpy.ndarray
        Shape ``(N,)``, 0..1.
    body_field : numpy.ndarray
        The Earth's field in the body frame, shape ``(N, 3)``, nT.
    raw : dict of str to numpy.ndarray
        Each compass's raw readings by name, shape ``(N, 3)``, nT.
    compasses : dict of str to FlightCompass
        Each compass's truth by name.
    """

    time: NDArray[np.float64]
    attitude: Any
    current: NDArray[np.float64]
    throttle: NDArray[np.float64]
    body_field: NDArray[np.float64]
    raw: dict[str, NDArray[np.float64]]
    compasses: dict[str, FlightCompass]

    @property
    def euler_degrees(self) -> NDArray[np.float64]:
        """Roll, pitch, yaw, shape ``(N, 3)``, degrees (yaw in [0, 360)), as ArduPilot logs them."""
        yaw, pitch, roll = self.attitude.as_euler("ZYX", degrees=True).T
        yaw = np.mod(yaw, 360.0)
        # mod of a tiny negative angle rounds to 360 itself.
        return np.column_stack([roll, pitch, np.where(yaw >= 360.0, 0.0, yaw)])


def simulate_flight(
    compasses: list[FlightCompass],
    *,
    seconds: float = 120.0,
    rate_hz: float = 25.0,
    field: ArrayLike = (18_500.0, 1_000.0, 46_500.0),
    rng: int | np.random.Generator | None = 0,
) -> Flight:
    """Fly a compass dance and read every compass on it.

    The vehicle spins in yaw at 30°/s while it rolls through ±150° and pitches through ±70° on
    periods of 23 s and 37 s (it is turned over, as in a compass dance), so that the Earth's
    field sweeps every direction of the body. The throttle swings between 0.05 and 0.65 on a
    period of 17 s and the current follows it from 4 A to 34 A, a period of its own, so that the
    field the current makes can be told from the Earth's. Each compass reads
    :meth:`FlightCompass.read`, all at the same instants.

    Parameters
    ----------
    compasses : list of FlightCompass
        The compasses on board, with their truth; names must differ.
    seconds : float, optional
        Length of the flight, s.
    rate_hz : float, optional
        Rate of every compass and of the attitude, Hz.
    field : array_like, optional
        The Earth's field (north, east, down), shape ``(3,)``, nT, or its magnitude (inclined
        60°). Default: about IGRF's near 52° N, 10° E.
    rng : int or numpy.random.Generator, optional
        Seed or generator of the noise (the motion is deterministic).

    Returns
    -------
    Flight
        ``N = seconds * rate_hz`` rows.

    Raises
    ------
    ValueError
        For a length or rate that is not > 0, a field that is not three finite numbers, or two
        compasses of one name.
    """
    from scipy.spatial.transform import Rotation

    for value, name in ((seconds, "seconds"), (rate_hz, "rate_hz")):
        if not (np.isfinite(value) and value > 0.0):
            raise ValueError(f"Expected `{name}` > 0, got {value!r}.")
    earth = _field_vector(field)
    names = [compass.name for compass in compasses]
    if len(set(names)) != len(names):
        raise ValueError(f"Expected compasses of different names, got {names}.")
    generator = np.random.default_rng(rng)
    time = np.arange(0.0, float(seconds), 1.0 / float(rate_hz))
    yaw = 30.0 * time
    roll = 150.0 * np.sin(2 * np.pi * time / 23.0)
    pitch = 70.0 * np.sin(2 * np.pi * time / 37.0 + 0.7)
    attitude = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]), degrees=True)
    throttle = 0.35 + 0.3 * np.sin(2 * np.pi * time / 17.0)
    current = 4.0 + 30.0 * (throttle - 0.05) / 0.6
    body_field = np.asarray(attitude.inv().apply(earth), dtype=np.float64)
    raw = {compass.name: compass.read(body_field, current, generator) for compass in compasses}
    return Flight(
        time=time,
        attitude=attitude,
        current=current,
        throttle=throttle,
        body_field=body_field,
        raw=raw,
        compasses={compass.name: compass for compass in compasses},
    )
