"""The estimators: statistics from a source of chunks, turned into calibrations.

- :mod:`~magalign.estimators.excitation`: what a recording determines, what motion is missing;
- :mod:`~magalign.estimators.alignment`: :func:`fit_alignment` (least squares, Wahba), and its
  robust and source-level forms; :mod:`~magalign.estimators.paper` (the paper's Eq. 5-8) and
  :mod:`~magalign.estimators.tls` (errors in variables) are its other methods;
- :mod:`~magalign.estimators.intrinsic`: :func:`fit_intrinsic`, one sensor's own errors;
- :mod:`~magalign.estimators.array`: :func:`fit_array`, every sensor of an array;
- :mod:`~magalign.estimators.delay`: :func:`fit_delay`, a delay with the alignment;
- :mod:`~magalign.estimators.robust`: the reweighting engine (it imports no estimator);
- :mod:`~magalign.estimators.bound`: :func:`crlb`, the Cramér-Rao bound.

Every ``fit_*`` takes in-memory arrays; every ``fit_*_source`` the rows of any
:class:`~magalign.reductions.sources.ChunkSource` (a file, say), through the same passes.
"""

from magalign.estimators.alignment import (
    fit_alignment,
    fit_alignment_robust,
    fit_alignment_robust_source,
    fit_alignment_source,
    solve_alignment,
)
from magalign.estimators.array import fit_array, fit_array_source
from magalign.estimators.bound import Bound, crlb
from magalign.estimators.delay import fit_delay, fit_delay_source
from magalign.estimators.intrinsic import (
    fit_intrinsic,
    fit_intrinsic_robust,
    fit_intrinsic_robust_source,
    fit_intrinsic_source,
)

__all__ = [
    "Bound",
    "crlb",
    "fit_alignment",
    "fit_alignment_robust",
    "fit_alignment_robust_source",
    "fit_alignment_source",
    "fit_array",
    "fit_array_source",
    "fit_delay",
    "fit_delay_source",
    "fit_intrinsic",
    "fit_intrinsic_robust",
    "fit_intrinsic_robust_source",
    "fit_intrinsic_source",
    "solve_alignment",
]
