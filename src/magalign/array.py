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

import dataclasses
import json
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import as_vectors
from magalign._version import __version__
from magalign.align import fit_alignment
from magalign.calibration import (
    Alignment,
    CalibrationDocument,
    Intrinsic,
    read_document,
    register,
)
from magalign.errors import CalibrationWarning
from magalign.intrinsic import fit_intrinsic

__all__ = ["ArrayCalibration", "fit_array"]


@register
@dataclass(frozen=True, eq=False)
class ArrayCalibration(CalibrationDocument):
    """The calibration of a whole array: per-sensor intrinsic fits and alignments.

    Attributes
    ----------
    reference : str
        The sensor whose calibrated frame all others are carried into.
    intrinsics : dict of str to Intrinsic
        Every sensor's own calibration, by name (the reference's included).
    alignments : dict of str to Alignment
        Every other sensor's alignment to the reference, on calibrated readings.
    positions : dict of str to numpy.ndarray
        Sensor positions ``(3,)`` in metres, where known (for gradients); may be empty.
    """

    TYPE: ClassVar[str] = "array_calibration"
    FORMAT_VERSION: ClassVar[int] = 1

    reference: str
    intrinsics: dict[str, Intrinsic]
    alignments: dict[str, Alignment]
    positions: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    @property
    def sensors(self) -> list[str]:
        """Sensor names, the reference first."""
        return [self.reference, *(name for name in self.intrinsics if name != self.reference)]

    def apply(self, readings: Mapping[str, ArrayLike]) -> dict[str, NDArray[np.float64]]:
        """Correct raw readings of the array into the reference sensor's calibrated frame.

        Parameters
        ----------
        readings : mapping of str to array_like
            Raw readings ``(N, 3)`` by sensor name, in the unit of the calibration; sensors
            the calibration does not know are refused.

        Returns
        -------
        dict of str to numpy.ndarray
            Corrected readings ``(N, 3)``, by name.
        """
        unknown = [name for name in readings if name not in self.intrinsics]
        if unknown:
            known = ", ".join(self.sensors)
            raise ValueError(f"No calibration for sensor(s) {', '.join(unknown)}; it has {known}.")
        corrected = {}
        for name, values in readings.items():
            calibrated = self.intrinsics[name].apply(values)
            if name != self.reference:
                calibrated = self.alignments[name].apply(calibrated)
            corrected[name] = calibrated
        return corrected

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields, with ``type`` and ``format_version``; each part nested whole."""
        return {
            "type": self.TYPE,
            "format_version": self.FORMAT_VERSION,
            "magalign_version": __version__,
            "direction": "corrected = alignment.matrix @ intrinsic.matrix @ (raw - offset)",
            "reference": self.reference,
            "positions": {name: value.tolist() for name, value in self.positions.items()},
            "intrinsics": {name: value.to_dict() for name, value in self.intrinsics.items()},
            "alignments": {name: value.to_dict() for name, value in self.alignments.items()},
        }

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> ArrayCalibration:
        """Rebuild from :meth:`to_dict`'s output, checking every part."""
        for name in ("reference", "intrinsics", "alignments"):
            if name not in document:
                raise ValueError(f"Array calibration file is missing the field {name!r}.")
        reference = document["reference"]
        intrinsics = {
            name: Intrinsic.from_dict(read_document(json.dumps(part), Intrinsic.TYPE))
            for name, part in document["intrinsics"].items()
        }
        alignments = {
            name: Alignment.from_dict(read_document(json.dumps(part), Alignment.TYPE))
            for name, part in document["alignments"].items()
        }
        if reference not in intrinsics:
            raise ValueError(f"Array calibration has no intrinsic calibration of {reference!r}.")
        missing = [name for name in intrinsics if name != reference and name not in alignments]
        if missing:
            raise ValueError(f"Array calibration has no alignment of {', '.join(missing)}.")
        positions = {
            name: np.asarray(value, dtype=np.float64)
            for name, value in document.get("positions", {}).items()
        }
        return cls(reference, intrinsics, alignments, positions)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ArrayCalibration):
            return NotImplemented
        return (
            self.reference == other.reference
            and self.intrinsics == other.intrinsics
            and self.alignments == other.alignments
            and self.positions.keys() == other.positions.keys()
            and all(np.array_equal(self.positions[k], other.positions[k]) for k in self.positions)
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays


def fit_array(
    readings: Mapping[str, ArrayLike],
    *,
    reference: str,
    field: float | None = None,
    intrinsic: str = "ellipsoid",
    alignment: str = "rotation",
    positions: Mapping[str, ArrayLike] | None = None,
    unit: str = "nT",
) -> ArrayCalibration:
    """Calibrate every sensor of an array and align it to the reference sensor's frame.

    Parameters
    ----------
    readings : mapping of str to array_like
        Raw readings ``(N, 3)`` by sensor name, sampled together while the array turned in a
        uniform field; one unit for all (nT, or counts with ``field=None``).
    reference : str
        The sensor whose calibrated frame is the array's.
    field : float, optional
        Local field magnitude in the readings' unit; None calibrates to unit magnitude.
    intrinsic : {"sphere", "diagonal", "ellipsoid"}, optional
        Model of each sensor's own errors (:func:`magalign.fit_intrinsic`).
    alignment : {"rotation", "linear", "affine"}, optional
        Model of the alignment of calibrated readings (:func:`magalign.fit_alignment`).
    positions : mapping of str to array_like, optional
        Sensor positions ``(3,)`` in metres, kept for gradients.
    unit : str, optional
        Unit of the readings, recorded in every part of the result.

    Returns
    -------
    ArrayCalibration
    """
    if reference not in readings:
        raise ValueError(
            f"No sensor {reference!r} among the readings ({', '.join(readings)}); name the "
            "reference sensor."
        )
    if len(readings) < 2:
        raise ValueError("An array needs at least two sensors.")
    arrays = {name: as_vectors(values, f"readings[{name!r}]") for name, values in readings.items()}
    lengths = {len(values) for values in arrays.values()}
    if len(lengths) != 1:
        raise ValueError("Every sensor's readings must have the same number of rows.")
    intrinsics = {}
    calibrated = {}
    for name, values in arrays.items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CalibrationWarning)
            intrinsics[name] = dataclasses.replace(
                fit_intrinsic(values, field=field, model=intrinsic), unit=unit
            )
        for warning in caught:
            warnings.warn(f"{name}: {warning.message}", CalibrationWarning, stacklevel=2)
        calibrated[name] = intrinsics[name].apply(values)
    alignments = {
        name: dataclasses.replace(
            fit_alignment(calibrated[reference], calibrated[name], model=alignment),
            reference_name=reference,
            sensor_name=name,
            unit=unit,
        )
        for name in arrays
        if name != reference
    }
    where = {} if positions is None else {k: np.asarray(v, float) for k, v in positions.items()}
    return ArrayCalibration(reference, intrinsics, alignments, where)
