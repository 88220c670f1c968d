r"""Field differences and gradient tensors of a sensor array.

For sensors at positions :math:`p_k` (metres) reading fields :math:`B_k` (nT) in one frame,
the field over the array is modelled to first order as

.. math::

    B_k \approx B_0 + G (p_k - \bar p),

with :math:`G` the 3×3 gradient tensor (nT/m). With four or more sensors not in one plane,
:func:`gradient_tensor` solves this by least squares at every sample; with fewer, only the
gradients along the baselines, :func:`baseline_gradients`, are defined. In a uniform field
both are zero: what remains after calibration (:func:`uniform_gradient_rms`) is the figure of
merit of an array calibration.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import as_vectors

__all__ = ["baseline_gradients", "gradient_tensor", "uniform_gradient_rms"]


def _positions(positions: Mapping[str, ArrayLike], names: list[str]) -> NDArray[np.float64]:
    missing = [name for name in names if name not in positions]
    if missing:
        raise ValueError(f"No position for sensor(s) {', '.join(missing)}.")
    array = np.array([np.asarray(positions[name], dtype=np.float64) for name in names])
    if array.shape != (len(names), 3) or not np.isfinite(array).all():
        raise ValueError("Expected each position to be three finite coordinates in metres.")
    return array


def baseline_gradients(
    fields: Mapping[str, ArrayLike],
    positions: Mapping[str, ArrayLike],
    *,
    reference: str,
) -> dict[str, NDArray[np.float64]]:
    """Field difference to the reference sensor over the baseline length, for every sensor.

    Parameters
    ----------
    fields : mapping of str to array_like
        Readings ``(N, 3)`` in nT, in one common frame, sampled together.
    positions : mapping of str to array_like
        Sensor positions ``(3,)`` in metres.
    reference : str
        The sensor the baselines start from.

    Returns
    -------
    dict of str to numpy.ndarray
        ``(B_k - B_ref) / |p_k - p_ref|`` for each other sensor, ``(N, 3)`` in nT/m.
    """
    names = [name for name in fields if name != reference]
    if reference not in fields:
        raise ValueError(f"No readings for the reference sensor {reference!r}.")
    base = as_vectors(fields[reference], f"fields[{reference!r}]")
    where = _positions(positions, [reference, *names])
    result = {}
    for index, name in enumerate(names, start=1):
        length = float(np.linalg.norm(where[index] - where[0]))
        if not length > 0.0:
            raise ValueError(f"Sensors {reference!r} and {name!r} are at the same position.")
        result[name] = (as_vectors(fields[name], f"fields[{name!r}]") - base) / length
    return result


def gradient_tensor(
    fields: Mapping[str, ArrayLike], positions: Mapping[str, ArrayLike]
) -> NDArray[np.float64]:
    """Least-squares gradient tensor ``G`` at every sample, ``(N, 3, 3)`` in nT/m.

    ``G[i, a, b]`` is ``∂B_a/∂x_b`` at sample ``i``, from ``B_k ≈ B_0 + G (p_k - p̄)``.

    Raises
    ------
    ValueError
        With fewer than four sensors, or sensors in one plane (the tensor is not determined;
        use :func:`baseline_gradients`).
    """
    names = list(fields)
    where = _positions(positions, names)
    centred = where - where.mean(axis=0)
    if len(names) < 4 or np.linalg.matrix_rank(centred, tol=1e-9 * np.abs(centred).max()) < 3:
        raise ValueError(
            "The gradient tensor needs four or more sensors not in one plane; use "
            "baseline_gradients for the gradients along the baselines."
        )
    design = np.column_stack([np.ones(len(names)), centred])  # (K, 4)
    solver = np.linalg.pinv(design)  # (4, K)
    stacked = np.stack([as_vectors(fields[name], f"fields[{name!r}]") for name in names], axis=1)
    coefficients = np.einsum("jk,nka->nja", solver, stacked)  # (N, 4, 3): B0 and Gᵀ
    return np.transpose(coefficients[:, 1:, :], (0, 2, 1))


def uniform_gradient_rms(
    fields: Mapping[str, ArrayLike],
    positions: Mapping[str, ArrayLike],
    *,
    reference: str,
) -> float:
    """RMS of the baseline gradients over all sensors, samples and components, nT/m.

    In a uniform field it should be zero: this is what misalignment and per-sensor errors
    leave, and what calibration removes down to the noise.
    """
    gradients = baseline_gradients(fields, positions, reference=reference)
    if not gradients:
        raise ValueError("Need at least two sensors for a gradient.")
    return float(np.sqrt(np.mean([np.mean(values**2) for values in gradients.values()])))
