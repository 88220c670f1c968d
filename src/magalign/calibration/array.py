"""The calibration of a whole array: each sensor's intrinsic calibration and its alignment.

The corrected reading of sensor :math:`k` in the reference's calibrated frame is
:math:`A_k M_k (r_k - o_k)`, with :math:`M_k, o_k` its :class:`~magalign.Intrinsic` and
:math:`A_k` its :class:`~magalign.Alignment` to the reference (the identity for the reference
itself). Made by :func:`magalign.fit_array`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from magalign._validation import LARGEST_VALUE
from magalign._version import __version__
from magalign.calibration._text import summary_of
from magalign.calibration.alignment import Alignment
from magalign.calibration.document import CalibrationDocument, check_header, register
from magalign.calibration.intrinsic import Intrinsic
from magalign.calibration.schema import ARRAY_CALIBRATION, numbers, validate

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

    def __repr__(self) -> str:
        intrinsic = self.intrinsics[self.reference]
        target = "unit magnitude" if intrinsic.field is None else f"{intrinsic.field:g}"
        return (
            f"<ArrayCalibration: {len(self.sensors)} sensors ({', '.join(self.sensors)}), "
            f"reference {self.reference!r}, {intrinsic.model} to {target}, in {self.unit}>"
        )

    def summary(self) -> str:
        """The table ``magalign fit --array`` and ``magalign info`` print."""
        return summary_of(self)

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
            A sensor's Dask array gives a lazy Dask array of the same rows, chunks and order
            (:meth:`Intrinsic.apply`, :meth:`Alignment.apply`).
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
        """Rebuild from :meth:`to_dict`'s output, checking every part.

        The document is checked against :data:`magalign.calibration.schema.ARRAY_CALIBRATION`,
        and each nested document as if read on its own (its header and its schema).

        Raises
        ------
        ValueError
            For the first field that is refused; the message says which part holds it.
        """
        values = validate(document, ARRAY_CALIBRATION)
        reference = values["reference"]
        intrinsics = {
            name: _part(Intrinsic, "intrinsics", name, part)
            for name, part in values["intrinsics"].items()
        }
        alignments = {
            name: _part(Alignment, "alignments", name, part)
            for name, part in values["alignments"].items()
        }
        if reference not in intrinsics:
            raise ValueError(f"Array calibration has no intrinsic calibration of {reference!r}.")
        missing = [name for name in intrinsics if name != reference and name not in alignments]
        if missing:
            raise ValueError(f"Array calibration has no alignment of {', '.join(missing)}.")
        for name, alignment in alignments.items():
            if name == reference:
                raise ValueError(
                    f"Array calibration has an alignment of its reference {name!r}, which "
                    "defines the frame and has none."
                )
            if name not in intrinsics:
                raise ValueError(
                    f"Array calibration has an alignment of {name!r} but no intrinsic "
                    "calibration of it."
                )
            if alignment.sensor_name not in (None, name):
                raise ValueError(
                    f"Array calibration's alignments[{name!r}] is of sensor "
                    f"{alignment.sensor_name!r}; it must be of {name!r}."
                )
            if alignment.reference_name not in (None, reference):
                raise ValueError(
                    f"Array calibration's alignments[{name!r}] is to sensor "
                    f"{alignment.reference_name!r}; it must be to the reference {reference!r}."
                )
        for name, intrinsic in intrinsics.items():
            if intrinsic.sensor_name not in (None, name):
                raise ValueError(
                    f"Array calibration's intrinsics[{name!r}] is of sensor "
                    f"{intrinsic.sensor_name!r}; it must be of {name!r}."
                )
        units = {intrinsic.unit for intrinsic in intrinsics.values()}
        if len(units) > 1:
            raise ValueError(
                f"Array calibration's intrinsic calibrations are in several units "
                f"({', '.join(sorted(units))}); an array is calibrated in one."
            )
        if len({intrinsic.field is None for intrinsic in intrinsics.values()}) > 1:
            raise ValueError(
                "Array calibration's intrinsic calibrations are some to a field, some to unit "
                "magnitude (field null): their readings cannot be aligned to one another."
            )
        positions = {}
        for name, value in (values["positions"] or {}).items():
            if name not in intrinsics:
                raise ValueError(
                    f"Array calibration has a position of {name!r}, which is none of its sensors."
                )
            array = numbers(f"positions[{name!r}]", value, (3,))
            if np.abs(array).max() > LARGEST_VALUE:
                raise ValueError(
                    f"Calibration field positions[{name!r}] holds a coordinate beyond "
                    f"{LARGEST_VALUE:g} m."
                )
            positions[name] = array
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


PartT = TypeVar("PartT", Intrinsic, Alignment)


def _part(kind: type[PartT], field: str, name: str, part: Any) -> PartT:
    """A nested document, checked as if read on its own; messages say where it is."""
    try:
        return kind.from_dict(check_header(part, kind.TYPE))
    except ValueError as error:
        raise ValueError(f"In {field}[{name!r}]: {error}") from None
