"""The reductions: sources of chunks, the one chunk loop, and every sufficient statistic.

- :mod:`~magalign.reductions.sources`: :class:`Chunk`, the :class:`ChunkSource` protocol,
  in-memory and derived sources, windows of rows with their neighbours;
- :mod:`~magalign.reductions.engine`: the loop (:func:`reduce`) and the :class:`Statistic`
  protocol;
- the statistics: :mod:`~magalign.reductions.linear` (least-squares moments about an anchor),
  :mod:`~magalign.reductions.quadratic` (the paper's normal equations),
  :mod:`~magalign.reductions.alignment` (both, for one alignment fit),
  :mod:`~magalign.reductions.quadric` (the ellipsoid fit's scatter),
  :mod:`~magalign.reductions.refinement` (one Gauss-Newton pass of the intrinsic fit),
  :mod:`~magalign.reductions.residuals` (residual covariance and exact order statistics, for
  robust fits), :mod:`~magalign.reductions.delay` (one Gauss-Newton pass of the delay fit).

Nothing here knows what a calibration is: the estimators (:mod:`magalign.estimators`) turn the
statistics into results.
"""

from magalign.reductions.engine import Joint, NoHints, Statistic, accumulate, reduce
from magalign.reductions.sources import (
    DEFAULT_CHUNK_ROWS,
    ArraySource,
    Chunk,
    ChunkSource,
    DerivedSource,
    Window,
    windows,
)

__all__ = [
    "DEFAULT_CHUNK_ROWS",
    "ArraySource",
    "Chunk",
    "ChunkSource",
    "DerivedSource",
    "Joint",
    "NoHints",
    "Statistic",
    "Window",
    "accumulate",
    "reduce",
    "windows",
]
