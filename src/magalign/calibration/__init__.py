"""The result documents: what a fit returns, applies itself, and saves as JSON.

- :class:`Alignment` (:mod:`~magalign.calibration.alignment`): one sensor to a reference;
- :class:`Intrinsic` (:mod:`~magalign.calibration.intrinsic`): one sensor's own errors;
- :class:`ArrayCalibration` (:mod:`~magalign.calibration.array`): a whole array;
- :class:`DelayFit` (:mod:`~magalign.calibration.delay`): a delay with the alignment at it;
- :class:`BodyAlignment` (:mod:`~magalign.calibration.body`): a magnetometer aligned to an
  attitude with the Earth's field, or to a gyroscope, with what was fitted along;
- :class:`RobustFit` (:mod:`~magalign.calibration.robust`): a robust fit and its outliers;
- :mod:`~magalign.calibration.document`: the JSON documents, their registry, :func:`save` and
  :func:`load`.

The estimators (:mod:`magalign.estimators`) make these; nothing here fits anything.
"""

from magalign.calibration.alignment import Alignment
from magalign.calibration.array import ArrayCalibration
from magalign.calibration.body import BodyAlignment
from magalign.calibration.delay import DelayFit
from magalign.calibration.document import CalibrationDocument, ParameterEstimate, load, save
from magalign.calibration.intrinsic import Intrinsic
from magalign.calibration.robust import RobustFit

__all__ = [
    "Alignment",
    "ArrayCalibration",
    "BodyAlignment",
    "CalibrationDocument",
    "DelayFit",
    "Intrinsic",
    "ParameterEstimate",
    "RobustFit",
    "load",
    "save",
]
