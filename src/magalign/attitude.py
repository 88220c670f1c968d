r"""Attitudes as references: quaternions and their conventions, the Earth's field seen by a body.

An attitude :math:`q_t` here is the rotation that carries a vector's coordinates in the body
frame into the world frame, :math:`v_{world} = R(q_t)\, v_{body}` (Hamilton's convention, as
the attitude of PX4's ``vehicle_attitude``, ArduPilot's ``ATT``, optical trackers and
:class:`scipy.spatial.transform.Rotation`). The world frame is east-north-up (``"ENU"``) or
north-east-down (``"NED"``, the autopilots'). A field fixed in the world, given by its east,
north and up components :math:`m_E`, is seen by the body as

.. math::

    b_t = R(q_t)^T m_{world}, \qquad m_{world} = m_E \ (\text{ENU}),\ (N, E, -U) \ (\text{NED}).

Quaternions are given scalar first (``"wxyz"``) or last (``"xyzw"``), and need not be of unit
norm (they are normalised); a quaternion and its negative are the same attitude. Euler angles
are given as the columns roll, pitch, yaw, in degrees (``"rpy-deg"``) or radians
(``"rpy-rad"``), for the aerospace sequence z-y-x of ArduPilot's ``ATT`` message,

.. math::

    R(q_t) = R_z(\psi_t)\, R_y(\theta_t)\, R_x(\phi_t)
    \qquad (\phi \text{ roll}, \theta \text{ pitch}, \psi \text{ yaw}),

which is :func:`magalign.euler_to_matrix` ``(yaw, pitch, roll)``; as with quaternions, the
angles carry the body's coordinates into the world frame's.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import as_choice
from magalign.errors import option
from magalign.rotation import euler_to_matrix

__all__ = [
    "ATTITUDE_CONVENTIONS",
    "EULER_CONVENTIONS",
    "FRAMES",
    "QUATERNION_CONVENTIONS",
    "body_rates",
    "field_in_body",
    "rotation_matrices",
    "world_vector",
]

QUATERNION_CONVENTIONS = ("wxyz", "xyzw")
"""Orders of a quaternion's components: the scalar first or last."""

EULER_CONVENTIONS = ("rpy-deg", "rpy-rad")
"""Euler angles as the columns roll, pitch, yaw (z-y-x), in degrees or radians."""

ATTITUDE_CONVENTIONS = QUATERNION_CONVENTIONS + EULER_CONVENTIONS
"""Every way an attitude may be given: quaternions scalar first or last, Euler angles."""

FRAMES = ("ENU", "NED")
"""World frames an attitude may rotate into: east-north-up, north-east-down."""


def rotation_matrices(attitude: ArrayLike, convention: str = "wxyz") -> NDArray[np.float64]:
    """Body-to-world rotation matrices of attitudes, ``(N, 3, 3)``.

    Parameters
    ----------
    attitude : array_like
        Quaternions, ``(N, 4)``, in the order ``convention`` names, or Euler angles roll,
        pitch, yaw, ``(N, 3)``, in degrees (``"rpy-deg"``) or radians (``"rpy-rad"``). Rows
        that are not finite give NaN matrices.
    convention : str, optional
        ``"wxyz"`` (scalar first), ``"xyzw"`` (scalar last), ``"rpy-deg"`` or ``"rpy-rad"``
        (:data:`ATTITUDE_CONVENTIONS`, module notes).

    Returns
    -------
    numpy.ndarray
        ``R(q_t)``, shape ``(N, 3, 3)``.

    Raises
    ------
    ValueError
        For a shape other than ``(N, 4)`` (quaternions) or ``(N, 3)`` (Euler angles), an
        unknown convention, or a quaternion of zero norm.
    """
    convention = as_choice(convention, "convention", ATTITUDE_CONVENTIONS)
    q = np.asarray(attitude, dtype=np.float64)
    if convention in EULER_CONVENTIONS:
        if q.ndim != 2 or q.shape[1] != 3:
            raise ValueError(
                f"Expected Euler angles (roll, pitch, yaw) of shape (N, 3) for "
                f"{option('convention', repr(convention), flag_value=convention)}, got {q.shape}."
            )
        roll, pitch, yaw = q.T
        matrices = euler_to_matrix(yaw, pitch, roll, degrees=convention == "rpy-deg")
        matrices = np.asarray(matrices, dtype=np.float64).reshape(-1, 3, 3)
        # One angle missing leaves some entries finite: the whole attitude is unknown.
        matrices[~np.all(np.isfinite(q), axis=1)] = np.nan
        return matrices
    if q.ndim != 2 or q.shape[1] != 4:
        euler = option("convention", "'rpy-deg'", flag_value="rpy-deg")
        raise ValueError(
            f"Expected quaternions of shape (N, 4) for "
            f"{option('convention', repr(convention), flag_value=convention)}, got {q.shape} "
            f"(Euler angles roll, pitch, yaw of shape (N, 3) take {euler})."
        )
    if convention == "xyzw":
        q = q[:, [3, 0, 1, 2]]
    norm = np.linalg.norm(q, axis=1)
    finite = np.isfinite(norm)
    if np.any(finite & ~(norm > 0.0)):
        row = int(np.flatnonzero(finite & ~(norm > 0.0))[0])
        raise ValueError(f"The quaternion of row {row} has zero norm: it is no attitude.")
    w, x, y, z = (q / norm[:, None]).T
    matrices = np.empty((q.shape[0], 3, 3))
    matrices[:, 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    matrices[:, 0, 1] = 2.0 * (x * y - w * z)
    matrices[:, 0, 2] = 2.0 * (x * z + w * y)
    matrices[:, 1, 0] = 2.0 * (x * y + w * z)
    matrices[:, 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    matrices[:, 1, 2] = 2.0 * (y * z - w * x)
    matrices[:, 2, 0] = 2.0 * (x * z - w * y)
    matrices[:, 2, 1] = 2.0 * (y * z + w * x)
    matrices[:, 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return matrices


def world_vector(field_enu: ArrayLike, frame: str = "ENU") -> NDArray[np.float64]:
    """A vector given as east, north, up in the coordinates of the world ``frame``, ``(3,)``."""
    frame = as_choice(frame, "frame", FRAMES)
    east, north, up = np.asarray(field_enu, dtype=np.float64).reshape(3)
    if frame == "NED":
        return np.array([north, east, -up])
    return np.array([east, north, up])


def field_in_body(
    attitude: ArrayLike, field_enu: ArrayLike, *, convention: str = "wxyz", frame: str = "ENU"
) -> NDArray[np.float64]:
    r"""The field :math:`R(q_t)^T m_{world}` the body sees at each attitude, ``(N, 3)``.

    Parameters
    ----------
    attitude : array_like
        Quaternions ``(N, 4)`` or Euler angles ``(N, 3)`` (:func:`rotation_matrices`).
    field_enu : array_like
        The world's field as east, north, up, ``(3,)``, in any unit (the result's).
    convention : str, optional
        The attitudes' convention (:data:`ATTITUDE_CONVENTIONS`).
    frame : str, optional
        The world frame the attitudes rotate into, ``"ENU"`` or ``"NED"``.

    Returns
    -------
    numpy.ndarray
        Shape ``(N, 3)``; NaN rows where the attitude is not finite.
    """
    matrices = rotation_matrices(attitude, convention)
    return np.asarray(
        np.einsum("tji,j->ti", matrices, world_vector(field_enu, frame)), dtype=np.float64
    )


def body_rates(
    attitude: ArrayLike, times: ArrayLike, *, convention: str = "wxyz"
) -> NDArray[np.float64]:
    r"""The body's angular rate in its own frame from a series of attitudes, rad/s, ``(N, 3)``.

    Between consecutive attitudes the body turns by :math:`R_t^T R_{t+1} =
    \exp([\omega\, \Delta t]_\times)` (the rate in the body frame), which gives the rate at
    the midpoint of each interval exactly for a constant rate; the rate at a sample is the
    mean of those on either side of it, weighted for uneven intervals (second order in the
    interval), and that of the one interval at either end.

    Parameters
    ----------
    attitude : array_like
        Quaternions ``(N, 4)`` or Euler angles ``(N, 3)``, body to world
        (:func:`rotation_matrices`), ``N >= 2``.
    times : array_like
        The attitudes' instants, seconds, increasing, ``(N,)``.
    convention : str, optional
        The attitudes' convention (:data:`ATTITUDE_CONVENTIONS`).

    Returns
    -------
    numpy.ndarray
        Shape ``(N, 3)``; NaN beside an attitude that is not finite.
    """
    matrices = rotation_matrices(attitude, convention)
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    if t.size != matrices.shape[0] or t.size < 2:
        raise ValueError(
            f"Expected as many increasing times as attitudes (at least 2), got {t.size} times "
            f"for {matrices.shape[0]} attitudes."
        )
    steps = np.diff(t)
    if not np.all(steps > 0.0):
        raise ValueError("The attitudes' times must increase strictly.")
    relative = np.einsum("tji,tjk->tik", matrices[:-1], matrices[1:])
    midpoint = _rotation_vectors(relative) / steps[:, None]
    rates = np.empty((t.size, 3))
    rates[0], rates[-1] = midpoint[0], midpoint[-1]
    before, after = steps[:-1, None], steps[1:, None]
    rates[1:-1] = (midpoint[:-1] * after + midpoint[1:] * before) / (before + after)
    return rates


def _rotation_vectors(matrices: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation vectors (axis times angle, rad) of rotation matrices, ``(N, 3)``."""
    from scipy.spatial.transform import Rotation

    finite = np.all(np.isfinite(matrices), axis=(1, 2))
    vectors = np.full((matrices.shape[0], 3), np.nan)
    if np.any(finite):
        vectors[finite] = Rotation.from_matrix(matrices[finite]).as_rotvec()
    return vectors
