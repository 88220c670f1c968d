r"""Rotation parameterisation of the paper (Eq. 1).

The misalignment of sensor 2 relative to sensor 1 is, for two orthogonal and equally scaled
sensors, a rotation written as three elementary rotations about the fixed axes,

.. math::

    H = R_z(\alpha)\, R_y(\beta)\, R_x(\gamma),

so that a reading of sensor 2 is carried into sensor 1's frame by :math:`B_1 = H B_2`
(Eq. 2). This is the intrinsic ``"ZYX"`` sequence of :class:`scipy.spatial.transform.Rotation`
(yaw ``alpha``, pitch ``beta``, roll ``gamma``).

The seed paper's expanded form of this product (its Eq. 3) has a misprint: element (3, 1) is
:math:`-\sin\beta`, not :math:`-\sin\alpha`. The functions here follow the product of Eq. 1.

Angles are in radians unless ``degrees=True``. The Euler angles returned by
:func:`matrix_to_euler` lie in :math:`\alpha, \gamma \in (-\pi, \pi]` and
:math:`\beta \in [-\pi/2, \pi/2]`.

References
----------
.. [1] Z. Lu, W. Kun, S. Long, "Research on Sensor Non-alignment Error Correction", Eq. 1-3.
.. [2] G. Wahba, "A Least Squares Estimate of Satellite Attitude", SIAM Review 7(3), 1965.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "EULER_COVARIANCE_COS_BETA",
    "GENERATORS",
    "GIMBAL_LOCK_COS_BETA",
    "euler_rate_matrix",
    "euler_to_matrix",
    "matrix_to_euler",
    "nearest_rotation",
    "skew",
    "skews",
    "turn_information",
    "turn_to_euler",
]

# Below this value of cos(beta) the yaw and roll axes coincide (gimbal lock) and only their sum
# or difference is defined; the angle error of the ordinary formulas grows as eps / cos(beta),
# so 1e-9 keeps it below about 1e-7 rad.
GIMBAL_LOCK_COS_BETA = 1e-9
# Euler-angle covariances and bounds are not reported this close to gimbal lock: the rate
# matrix T is nearly singular there, and the angles' errors, though finite, no longer describe
# the rotation's (a turn's error of 1e-6 rad becomes an angle error of order 1 rad).
EULER_COVARIANCE_COS_BETA = 1e-6


def euler_to_matrix(
    alpha: ArrayLike, beta: ArrayLike, gamma: ArrayLike, *, degrees: bool = False
) -> NDArray[np.float64]:
    r"""Rotation matrix :math:`R_z(\alpha) R_y(\beta) R_x(\gamma)` of the paper's Eq. 1.

    Parameters
    ----------
    alpha, beta, gamma : float or array_like
        Rotation angles about z, y and x, broadcast against each other; shape ``(...)``.
        Radians, or degrees with ``degrees=True``.
    degrees : bool, optional
        Interpret the angles as degrees.

    Returns
    -------
    numpy.ndarray
        Shape ``(..., 3, 3)``: ``(3, 3)`` for scalar angles, ``(M, 3, 3)`` for ``M`` angles.

    Examples
    --------
    >>> import numpy as np
    >>> H = euler_to_matrix(90.0, 0.0, 0.0, degrees=True)
    >>> np.round(H @ [1.0, 0.0, 0.0], 12) + 0.0
    array([0., 1., 0.])
    """
    a, b, g = np.broadcast_arrays(
        *(np.asarray(angle, dtype=np.float64) for angle in (alpha, beta, gamma))
    )
    if degrees:
        a, b, g = np.deg2rad(a), np.deg2rad(b), np.deg2rad(g)
    ca, sa = np.cos(a), np.sin(a)
    cb, sb = np.cos(b), np.sin(b)
    cg, sg = np.cos(g), np.sin(g)
    # The product of Eq. 1 written out (Eq. 3 with its (3, 1) element corrected to -sin(beta)).
    rows = (
        (ca * cb, -sa * cg + ca * sb * sg, sa * sg + ca * sb * cg),
        (sa * cb, ca * cg + sa * sb * sg, -ca * sg + sa * sb * cg),
        (-sb, cb * sg, cb * cg),
    )
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def nearest_rotation(matrix: ArrayLike) -> NDArray[np.float64]:
    r"""Rotation closest to ``matrix`` in the Frobenius norm; never a reflection.

    Solves :math:`\min_{R \in SO(3)} \lVert R - M \rVert_F` by the singular value decomposition
    :math:`M = U S V^T`, :math:`R = U \operatorname{diag}(1, 1, \det(U V^T)) V^T` [2]_. The
    determinant correction turns the nearest orthogonal matrix into the nearest proper rotation
    where ``det(M) < 0``.

    Parameters
    ----------
    matrix : array_like
        Shape ``(..., 3, 3)``.

    Returns
    -------
    numpy.ndarray
        Shape ``(..., 3, 3)``, orthogonal with determinant +1.
    """
    m = np.asarray(matrix, dtype=np.float64)
    u, _, vt = np.linalg.svd(m)
    sign = np.sign(np.linalg.det(u @ vt))
    sign = np.where(sign == 0.0, 1.0, sign)
    u = u.copy()
    u[..., :, 2] *= sign[..., None]
    return np.asarray(u @ vt, dtype=np.float64)


def matrix_to_euler(matrix: ArrayLike, *, degrees: bool = False) -> NDArray[np.float64]:
    r"""Euler angles ``[alpha, beta, gamma]`` of the rotation nearest to ``matrix`` (Eq. 1).

    A matrix that is not a rotation (as Table 1's, which has determinant 0.055) is first
    projected onto SO(3) by :func:`nearest_rotation`; its angles are those of that projection.

    Parameters
    ----------
    matrix : array_like
        Shape ``(3, 3)`` or ``(..., 3, 3)``.
    degrees : bool, optional
        Return degrees instead of radians.

    Returns
    -------
    numpy.ndarray
        Shape ``(3,)`` or ``(..., 3)``: ``alpha`` and ``gamma`` in :math:`(-\pi, \pi]`,
        ``beta`` in :math:`[-\pi/2, \pi/2]`.

    Notes
    -----
    From Eq. 1, :math:`R_{31} = -\sin\beta`, :math:`R_{21}/R_{11} = \tan\alpha` and
    :math:`R_{32}/R_{33} = \tan\gamma`. At gimbal lock, :math:`\beta = \pm 90°`
    (:math:`\cos\beta` below ``GIMBAL_LOCK_COS_BETA``), the z and x axes of the sequence
    coincide and only :math:`\alpha \mp \gamma` is determined; the convention is then
    :math:`\gamma = 0`, with :math:`\alpha` carrying the whole turn, which reproduces the matrix.
    """
    r = nearest_rotation(matrix)
    cos_beta = np.hypot(r[..., 0, 0], r[..., 1, 0])
    beta = np.arctan2(-r[..., 2, 0], cos_beta)
    locked = cos_beta < GIMBAL_LOCK_COS_BETA
    alpha = np.where(
        locked,
        np.arctan2(-r[..., 0, 1], r[..., 1, 1]),
        np.arctan2(r[..., 1, 0], r[..., 0, 0]),
    )
    gamma = np.where(locked, 0.0, np.arctan2(r[..., 2, 1], r[..., 2, 2]))
    angles = np.stack([alpha, beta, gamma], axis=-1)
    return np.rad2deg(angles) if degrees else angles


def euler_rate_matrix(angles: ArrayLike) -> NDArray[np.float64]:
    r"""Map from Euler-angle increments to the small rotation they cause, in the outer frame.

    For :math:`R = R_z(\alpha) R_y(\beta) R_x(\gamma)`, a change of the angles turns the frame by
    the rotation vector :math:`\delta\theta = T\,[\delta\alpha, \delta\beta, \delta\gamma]^T`,
    with :math:`T = [e_z,\; R_z(\alpha) e_y,\; R_z(\alpha) R_y(\beta) e_x]` (columns), so that
    :math:`R + \delta R \approx \exp([\delta\theta]_\times) R`. :math:`T` is singular at gimbal
    lock (:math:`\cos\beta = 0`).

    Parameters
    ----------
    angles : array_like
        ``[alpha, beta, gamma]`` in radians, shape ``(3,)``.

    Returns
    -------
    numpy.ndarray
        ``T``, shape ``(3, 3)``.
    """
    alpha, beta, _ = np.asarray(angles, dtype=np.float64)
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    return np.array(
        [
            [0.0, -sa, ca * cb],
            [0.0, ca, sa * cb],
            [1.0, 0.0, -sb],
        ]
    )


def skew(vector: ArrayLike) -> NDArray[np.float64]:
    r"""The cross-product matrix :math:`[v]_\times`, with :math:`[v]_\times u = v \times u`.

    Parameters
    ----------
    vector : array_like
        Shape ``(3,)``.

    Returns
    -------
    numpy.ndarray
        Shape ``(3, 3)``, antisymmetric.
    """
    x, y, z = np.asarray(vector, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def skews(vectors: ArrayLike) -> NDArray[np.float64]:
    r"""The cross-product matrices :math:`[v_t]_\times` of many vectors at once.

    Parameters
    ----------
    vectors : array_like
        Shape ``(N, 3)``.

    Returns
    -------
    numpy.ndarray
        Shape ``(N, 3, 3)``: :func:`skew` of each row.
    """
    x, y, z = np.asarray(vectors, dtype=np.float64).T
    zero = np.zeros_like(x)
    return np.stack(
        [np.stack([zero, -z, y], 1), np.stack([z, zero, -x], 1), np.stack([-y, x, zero], 1)], 1
    )


GENERATORS = np.array([skew(axis) for axis in np.eye(3)])
r"""The generators :math:`E_k = [e_k]_\times` of small rotations, shape ``(3, 3, 3)``:
:math:`[u]_\times = \sum_k u_k E_k`."""


def turn_information(
    second_moment: NDArray[np.float64], weight: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    r"""Information of a small turn from vectors :math:`u_i` seen with residual weight :math:`W`.

    For residuals :math:`e_i \approx -[u_i]_\times \delta\theta` of a small turn
    :math:`R = \exp([\delta\theta]_\times) R_0` (:math:`u_i = R_0 s_i`), the information is

    .. math::

        J = \sum_i [u_i]_\times^T W [u_i]_\times
          = \sum_{kl} U_{kl}\, E_k^T W E_l, \qquad U = \sum_i u_i u_i^T,

    which needs only the second moment :math:`U`.

    Parameters
    ----------
    second_moment : numpy.ndarray
        :math:`U`, shape ``(3, 3)``.
    weight : numpy.ndarray, optional
        :math:`W`, shape ``(3, 3)``: the inverse residual covariance, or a long-run covariance
        for the middle of a sandwich. Default the identity.

    Returns
    -------
    numpy.ndarray
        :math:`J`, shape ``(3, 3)``.
    """
    if weight is None:
        information = np.einsum("kl,kai,laj->ij", second_moment, GENERATORS, GENERATORS)
    else:
        information = np.einsum("kl,kai,ab,lbj->ij", second_moment, GENERATORS, weight, GENERATORS)
    return np.asarray(information, dtype=np.float64)


def turn_to_euler(angles: ArrayLike) -> NDArray[np.float64] | None:
    r"""The map :math:`T^{-1}` from a small turn to the Euler angles' increments, or None.

    The inverse of :func:`euler_rate_matrix`: a covariance :math:`C` of the turn becomes
    :math:`T^{-1} C T^{-T}` in the angles. None within :data:`EULER_COVARIANCE_COS_BETA` of
    gimbal lock, where the angles no longer describe a small turn.

    Parameters
    ----------
    angles : array_like
        ``[alpha, beta, gamma]`` in radians, shape ``(3,)``.

    Returns
    -------
    numpy.ndarray or None
        Shape ``(3, 3)``.
    """
    values = np.asarray(angles, dtype=np.float64)
    if abs(np.cos(values[1])) < EULER_COVARIANCE_COS_BETA:
        return None
    return np.asarray(np.linalg.inv(euler_rate_matrix(values)), dtype=np.float64)
