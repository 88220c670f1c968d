"""Coverage of the sphere of field directions: the cells seen, and the turn that fills the gaps.

The cells are those of :mod:`magalign.reductions.refinement` (:data:`COVERAGE_CELLS` equal-area
cells, bands of equal height in z by sectors of longitude), the same that ``magalign info``
counts, so that the page and the text agree on the number of gaps.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from magalign.reductions.refinement import (
    COVERAGE_BANDS,
    COVERAGE_CELLS,
    COVERAGE_SECTORS,
    cells_hit,
)

__all__ = [
    "AXIS_COSINE",
    "COVERAGE_BANDS",
    "COVERAGE_CELLS",
    "COVERAGE_SECTORS",
    "Coverage",
    "coverage",
    "unit_directions",
]

AXIS_COSINE = float(np.cos(np.radians(30.0)))
"""A body axis counts as having pointed along (or against) the field where some direction came
within 30° of it: near enough that a fit sees the sensor's response along that axis in full."""

# Each signed body axis, and the turn that brings it along the field. The field points mostly
# down away from the equator, so "along the field" reads as "down" for a body frame of x forward,
# y right, z down (the autopilots' FRD).
_MOTIONS = (
    ("+x", "turn it nose-down (its +x axis along the field)"),
    ("-x", "turn it nose-up (its -x axis along the field)"),
    ("+y", "roll it onto its right side (its +y axis along the field)"),
    ("-y", "roll it onto its left side (its -y axis along the field)"),
    ("+z", "hold it level, right way up (its +z axis along the field)"),
    ("-z", "turn it upside down (its -z axis along the field)"),
)


class Coverage:
    """Which cells a sensor's field directions fell into, and which body axes they missed.

    Attributes
    ----------
    hits : numpy.ndarray
        Boolean, shape ``(COVERAGE_CELLS,)``: the cells seen, in the order of
        :func:`magalign.reductions.refinement.cells_hit` (band-major, z from -1 up).
    gaps : int
        The number of cells not seen.
    missing_axes : tuple of str
        The signed body axes (``"+x"``, ...) that never came within 30° of the field.
    motions : tuple of str
        For each missing axis, the turn that would bring it along the field, in words.
    """

    def __init__(self, hits: NDArray[np.bool_], missing: list[tuple[str, str]]):
        self.hits = hits
        self.gaps = int(COVERAGE_CELLS - np.count_nonzero(hits))
        self.missing_axes = tuple(axis for axis, _ in missing)
        self.motions = tuple(motion for _, motion in missing)


def unit_directions(vectors: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rows of ``vectors`` ``(N, 3)`` scaled to unit length; zero and non-finite rows dropped."""
    norms = np.linalg.norm(vectors, axis=1)
    keep = np.isfinite(norms) & (norms > 0.0)
    return np.asarray(vectors[keep] / norms[keep, None], dtype=np.float64)


def coverage(vectors: NDArray[np.float64]) -> Coverage:
    """The coverage of the field directions of ``vectors`` ``(N, 3)`` (any unit), all rows used."""
    directions = unit_directions(vectors)
    if directions.shape[0] == 0:
        return Coverage(np.zeros(COVERAGE_CELLS, dtype=bool), list(_MOTIONS))
    hits = cells_hit(directions)
    reach = np.concatenate([directions.max(axis=0), -directions.min(axis=0)])
    # reach: the largest cosine to +x, +y, +z, then to -x, -y, -z.
    order = (0, 3, 1, 4, 2, 5)
    missing = [_MOTIONS[index] for index, k in enumerate(order) if not reach[k] >= AXIS_COSINE]
    return Coverage(hits, missing)
