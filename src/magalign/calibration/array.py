"""The calibration of a whole array: each sensor's intrinsic calibration and its alignment.

The corrected reading of sensor :math:`k` in the reference's calibrated frame is
:math:`A_k M_k (r_k - o_k)`, with :math:`M_k, o_k` its :class:`~magalign.Intrinsic` and
:math:`A_k` its :class:`~magalign.Alignment` to the reference (the identity for the reference
itself). Made by :func:`magalign.fit_array`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._version import __version__
from magalign.calibration.alignment import Alignment
from magalign.calibration.document import CalibrationDocument, read_document, register
from magalign.calibration.intrinsic import Intrinsic

__all__ = ["ArrayCalibration"]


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

    def apply(
        self, readings: Mapping[str, ArrayLike], *, unit: str | None = None
    ) -> dict[str, NDArray[np.float64]]:
        """Correct raw readings of the array into the reference sensor's calibrated frame.

        Parameters
        ----------
        readings : mapping of str to array_like
            Raw readings ``(N, 3)`` by sensor name, in ``unit``; sensors the calibration does
            not know are refused.
        unit : str, optional
            Unit of the readings (default: the calibration's). Another physical unit converts
            the offsets (:meth:`Intrinsic.apply`); ``counts`` against a physical unit is
            refused.

        Returns
        -------
        dict of str to numpy.ndarray
            Corrected readings ``(N, 3)``, by name: in ``unit`` where the sensors were
            calibrated to a field, of unit magnitude where they were not (``field`` None).
        """
        unknown = [name for name in readings if name not in self.intrinsics]
        if unknown:
            known = ", ".join(self.sensors)
            raise ValueError(f"No calibration for sensor(s) {', '.join(unknown)}; it has {known}.")
        corrected = {}
        for name, values in readings.items():
            intrinsic = self.intrinsics[name]
            calibrated = intrinsic.apply(values, unit=unit)
            if name != self.reference:
                # Readings calibrated to unit magnitude are dimensionless, as the alignment's
                # data were: no unit to convert.
                aligned_unit = None if intrinsic.field is None else unit
                calibrated = self.alignments[name].apply(calibrated, unit=aligned_unit)
            corrected[name] = calibrated
        return corrected

    @property
    def unit(self) -> str:
        """The unit the array was calibrated in (that of its reference sensor)."""
        return self.intrinsics[self.reference].unit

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
