r"""Whole arrays from raw readings: each sensor calibrated, then aligned to one frame.

For every sensor :math:`k` of an array sampled together while it turns in a uniform field:

1. its own errors are removed by :func:`magalign.fit_intrinsic`,
   :math:`c_k = M_k (r_k - o_k)` with :math:`M_k` symmetric, so that :math:`|c_k|` is the
   field's magnitude; what is left of the sensor's attitude is a rotation;
2. that rotation relative to the reference sensor is estimated by
   :func:`magalign.fit_alignment` on the calibrated readings,
   :math:`c_{ref} \approx A_k c_k` (by default a rotation, as the paper's premise now holds).

The corrected reading of sensor :math:`k` in the reference's calibrated frame is
:math:`A_k M_k (r_k - o_k)`; for the reference, :math:`A = I`.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import as_choice, as_count, as_unit, as_vectors
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.intrinsic import Intrinsic
from magalign.errors import CalibrationWarning, option
from magalign.estimators.alignment import fit_alignment_source
from magalign.estimators.intrinsic import fit_intrinsic_source
from magalign.models import (
    ALIGNMENT_MODELS,
    DEFAULT_INTRINSIC_MODEL,
    INTRINSIC_MODELS,
    ROBUST_LOSSES,
)
from magalign.reductions.dask import lazy_source
from magalign.reductions.partitioned import is_lazy
from magalign.reductions.sources import (
    DEFAULT_CHUNK_ROWS,
    ArraySource,
    Chunk,
    ChunkSource,
    DerivedSource,
)

__all__ = ["DEFAULT_ARRAY_ALIGNMENT_MODEL", "fit_array", "fit_array_source"]

DEFAULT_ARRAY_ALIGNMENT_MODEL = "rotation"
"""The alignment model of an array calibration: once each sensor is calibrated on its own, what
is left between two of them is a rotation (the paper's premise then holds)."""


def fit_array(
    readings: Mapping[str, ArrayLike],
    *,
    reference: str,
    field: float | None = None,
    intrinsic_model: str = DEFAULT_INTRINSIC_MODEL,
    alignment_model: str = DEFAULT_ARRAY_ALIGNMENT_MODEL,
    loss: str | None = None,
    positions: Mapping[str, ArrayLike] | None = None,
    unit: str = "nT",
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    time_ordered: bool = True,
) -> ArrayCalibration:
    """Calibrate every sensor of an array and align it to the reference sensor's frame.

    Parameters
    ----------
    readings : mapping of str to array_like
        Raw readings ``(N, 3)`` by sensor name, sampled together while the array turned in a
        uniform field; one unit for all (``unit``).
    reference : str
        The sensor whose calibrated frame is the array's.
    field : float, optional
        Local field magnitude in ``unit``; None calibrates to unit magnitude.
    intrinsic_model : {"ellipsoid", "diagonal", "sphere"}, optional
        Model of each sensor's own errors (:func:`magalign.fit_intrinsic`).
    alignment_model : {"rotation", "linear", "affine"}, optional
        Model of the alignment of calibrated readings (:func:`magalign.fit_alignment`).
        Default ``"rotation"`` (:data:`DEFAULT_ARRAY_ALIGNMENT_MODEL`).
    loss : {"huber", "tukey"}, optional
        Fit every part with this robust loss (:mod:`magalign.estimators.robust`).
    positions : mapping of str to array_like, optional
        Sensor positions ``(3,)`` in metres, kept for gradients.
    unit : str, optional
        Unit of the readings, recorded in every part of the result. Default nT.
    chunk_rows : int, optional
        Rows per chunk of every pass.
    time_ordered : bool, optional
        Whether the rows are in time order (default True): the covariance of every part (each
        sensor's intrinsic calibration and alignment) then holds for residuals correlated in
        time (:mod:`magalign.estimators.long_run`), and each part's ``covariance_kind`` and
        ``effective_samples`` say which it reports. False reports the covariances of
        independent residuals.

    Returns
    -------
    ArrayCalibration
    """
    if reference not in readings:
        raise ValueError(
            f"No sensor {reference!r} among the readings ({', '.join(readings)}); name the "
            f"reference sensor ({option('reference')})."
        )
    if len(readings) < 2:
        raise ValueError("An array needs at least two sensors.")
    source: ChunkSource
    if any(map(is_lazy, readings.values())):
        labels = {name: f"readings[{name!r}]" for name in readings}
        lazy = lazy_source(readings, labels=labels)
        lazy.require_finite(*lazy.names)
        source = lazy
    else:
        arrays = {
            name: as_vectors(values, f"readings[{name!r}]") for name, values in readings.items()
        }
        lengths = {len(values) for values in arrays.values()}
        if len(lengths) != 1:
            raise ValueError("Every sensor's readings must have the same number of rows.")
        source = ArraySource(arrays)
    return fit_array_source(
        source,
        reference=reference,
        field=field,
        intrinsic_model=intrinsic_model,
        alignment_model=alignment_model,
        loss=loss,
        positions=positions,
        unit=unit,
        chunk_rows=chunk_rows,
        time_ordered=time_ordered,
    )


def fit_array_source(
    source: ChunkSource,
    *,
    reference: str,
    sensors: Sequence[str] | None = None,
    field: float | None = None,
    intrinsic_model: str = DEFAULT_INTRINSIC_MODEL,
    alignment_model: str = DEFAULT_ARRAY_ALIGNMENT_MODEL,
    loss: str | None = None,
    positions: Mapping[str, ArrayLike] | None = None,
    unit: str = "nT",
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    time_ordered: bool = True,
) -> ArrayCalibration:
    """:func:`fit_array` of the rows of any source of chunks, one sensor at a time.

    Each sensor's intrinsic calibration makes its own passes over the source; the alignments
    one pass each, on the readings calibrated chunk by chunk.

    Parameters
    ----------
    source : ChunkSource
        Chunks holding one ``(m, 3)`` array per sensor, finite, in ``unit``, named by sensor.
    reference : str
        The sensor whose calibrated frame is the array's.
    sensors : sequence of str, optional
        The sensors to calibrate (default: every array of the source).
    field, intrinsic_model, alignment_model, loss, positions, unit, chunk_rows, time_ordered
        As for :func:`fit_array`.

    Returns
    -------
    ArrayCalibration
    """
    names = list(source.names if sensors is None else sensors)
    if reference not in names:
        raise ValueError(f"No sensor {reference!r} among {', '.join(names)}.")
    as_choice(intrinsic_model, "intrinsic_model", INTRINSIC_MODELS)
    as_choice(alignment_model, "alignment_model", ALIGNMENT_MODELS)
    if loss is not None:
        as_choice(loss, "loss", ROBUST_LOSSES)
    as_count(chunk_rows, "chunk_rows")
    unit = as_unit(unit)
    intrinsics = {}
    for name in names:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CalibrationWarning)
            intrinsics[name] = fit_intrinsic_source(
                _sensor_view(source, name),
                loss=loss,
                field=field,
                model=intrinsic_model,
                unit=unit,
                sensor_name=name,
                chunk_rows=chunk_rows,
                time_ordered=time_ordered,
            )
        for warning in caught:
            warnings.warn(f"{name}: {warning.message}", CalibrationWarning, stacklevel=2)
    alignments = {
        name: fit_alignment_source(
            _calibrated_pair(source, reference, name, intrinsics),
            loss=loss,
            model=alignment_model,
            unit=unit,
            reference_name=reference,
            sensor_name=name,
            chunk_rows=chunk_rows,
            time_ordered=time_ordered,
        )
        for name in names
        if name != reference
    }
    where = {} if positions is None else {k: np.asarray(v, float) for k, v in positions.items()}
    return ArrayCalibration(reference, intrinsics, alignments, where)


def _sensor_view(source: ChunkSource, name: str) -> DerivedSource:
    """One sensor's readings as the ``"readings"`` of an intrinsic fit."""

    def arrays(chunk: Chunk) -> dict[str, NDArray[np.float64]]:
        return {"readings": chunk[name]}

    return DerivedSource(source, arrays=arrays, names=("readings",))


def _calibrated_pair(
    source: ChunkSource, reference: str, name: str, intrinsics: Mapping[str, Intrinsic]
) -> DerivedSource:
    """The reference's and one sensor's calibrated readings, chunk by chunk."""

    def arrays(chunk: Chunk) -> dict[str, NDArray[np.float64]]:
        return {
            "reference": intrinsics[reference].apply(chunk[reference]),
            "sensor": intrinsics[name].apply(chunk[name]),
        }

    return DerivedSource(source, arrays=arrays, names=("reference", "sensor"))
