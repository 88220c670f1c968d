r"""Readings taken at a sensor's own instants, carried onto other instants by a cubic spline.

While an array turns, the field each sensor sees changes by :math:`\dot s \approx |\omega| B`
per second (about 260 nT per sample at 30°/s and 100 Hz in a 50,000 nT field). Two sensors
read at different instants then disagree by that change times the time between them, which a
fit of ``reference ≈ H @ sensor`` takes partly for a misalignment.

Resampling. :func:`resample` carries readings taken at a sensor's own instants onto other
instants with the *not-a-knot cubic spline* through the samples, component by component
(:class:`scipy.interpolate.CubicSpline`, [1]_). The field seen by a turning sensor is smooth (a
sum of sinusoids at the turning rates), and for a function with four continuous derivatives the
interpolation error is of fourth order in the spacing :math:`h`,

.. math::

    \lVert f - S f \rVert_\infty \le K h^4 \lVert f^{(4)} \rVert_\infty ,

with :math:`K = 5/384` for a spline with exact end slopes [2]_; the not-a-knot ends, which need
no slopes, have a constant of the same order [1]_ (measured here on sinusoids: about
:math:`2.2 \times 5/384` within a few samples of the ends, :math:`0.2 \times 5/384` in the
interior, so that :math:`K = 2.5 \times 5/384 \approx 1/30` holds throughout). Cubic
polynomials are reproduced exactly. For a field of magnitude :math:`B` turning at
:math:`\omega`, :math:`\lVert f^{(4)} \rVert \lesssim B \omega^4`, so the error is about
:math:`\tfrac{5}{384} B (\omega h)^4` away from the ends: 5e-7 nT at 30°/s and 0.01 nT at
360°/s, for 50,000 nT sampled at 100 Hz. The spline is linear in the data, so noise stays
Gaussian and zero-mean after resampling; a shape-preserving interpolant (PCHIP, [3]_) is not: it
flattens every local extremum of the noisy data, where a turning sensor's components peak, and
is only of third order. Targets outside the sampled span are never extrapolated.

Streaming. :class:`ResampledSource` resamples a sensor onto the reference's instants chunk by
chunk, for recordings of any size: each chunk's targets are interpolated by the spline through
the sensor's samples around them, from :data:`SPLINE_HALO` samples before the first to as many
after the last. The spline's weights decay by :math:`2 - \sqrt 3 \approx 0.27` per sample, so
the local spline agrees with the one through every sample to about :math:`0.27^{40} \approx
10^{-23}` of the field's variation, far below float64's rounding; at the recording's ends both
have the same not-a-knot condition.

References
----------
.. [1] C. de Boor, "A Practical Guide to Splines", revised ed., Springer, 2001, ch. IV-V.
.. [2] C. A. Hall, W. W. Meyer, "Optimal error bounds for cubic spline interpolation",
   J. Approximation Theory 16(2), 1976.
.. [3] F. N. Fritsch, R. E. Carlson, "Monotone piecewise cubic interpolation", SIAM J.
   Numerical Analysis 17(2), 1980.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from magalign._validation import (
    as_choice,
    as_times,
    as_vectors,
    require_increasing,
    require_same_rows,
)
from magalign.errors import option
from magalign.reductions.sources import Chunk, ChunkSource

__all__ = [
    "OUTSIDE",
    "SPLINE_BLOCK_ROWS",
    "SPLINE_HALO",
    "ResampledSource",
    "local_spline",
    "resample",
    "spline",
]

OUTSIDE = ("raise", "nan")
"""What :func:`resample` does with target times outside the sampled span."""

# Fewest samples for a genuine not-a-knot cubic: with three or two, scipy's spline falls back to
# a parabola or a line, of lower order than documented.
_MINIMUM_SPLINE_SAMPLES = 4

SPLINE_HALO = 40
"""Samples of context on each side of a stretch interpolated by a local spline (module notes)."""


SPLINE_BLOCK_ROWS = 4096
"""Instants interpolated by one local spline at most (:func:`local_spline`): scipy's spline
through ``n`` samples holds some 30 float64 values a sample while it is built and evaluated
(about 20 MB for a batch of 65,536 rows), so a batch is interpolated a block at a time."""


def spline(times: NDArray[np.float64], values: NDArray[np.float64]) -> CubicSpline:
    """The interpolant of the module: not-a-knot cubic spline per component, no extrapolation."""
    return CubicSpline(times, values, axis=0, bc_type="not-a-knot", extrapolate=False)


def local_spline(
    times: NDArray[np.float64], values: NDArray[np.float64], wanted: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``values`` ``(n, k)`` taken at ``times`` ``(n,)``, interpolated at ``wanted`` ``(m,)``.

    ``wanted`` not decreasing, within the samples' span. Each block of
    :data:`SPLINE_BLOCK_ROWS` instants is interpolated by the spline through the samples
    around it, :data:`SPLINE_HALO` more on each side (module notes: the same values, to
    rounding, as one spline through all of them), so that memory stays that of a block.
    """
    result = np.empty((wanted.size, values.shape[1]))
    for start in range(0, wanted.size, SPLINE_BLOCK_ROWS):
        part = wanted[start : start + SPLINE_BLOCK_ROWS]
        low = max(int(np.searchsorted(times, part[0], side="left")) - SPLINE_HALO - 1, 0)
        high = int(np.searchsorted(times, part[-1], side="right")) + SPLINE_HALO + 1
        high = min(high, len(times))
        if high - low < _MINIMUM_SPLINE_SAMPLES:
            low, high = max(high - _MINIMUM_SPLINE_SAMPLES, 0), max(high, _MINIMUM_SPLINE_SAMPLES)
        result[start : start + part.size] = spline(times[low:high], values[low:high])(part)
    return result


def resample(
    times: ArrayLike,
    values: ArrayLike,
    onto: ArrayLike,
    *,
    outside: str = "raise",
) -> NDArray[np.float64]:
    """Readings taken at a sensor's own instants, interpolated onto other instants.

    Interpolates each component with the not-a-knot cubic spline through the samples (see the
    module notes: error below ``h⁴ max|f''''| / 30`` for a smooth field, ``h`` the largest
    spacing; exact for cubic polynomials). Never extrapolates.

    Parameters
    ----------
    times : array_like
        Instants at which ``values`` were taken, shape ``(N,)``, strictly increasing, in any
        time unit (the same as ``onto``), at least 4 samples.
    values : array_like
        Readings, shape ``(N, 3)``, nT (any unit: the interpolation is linear in the data).
    onto : array_like
        Instants to interpolate at, shape ``(M,)``, in any order, same unit as ``times``.
    outside : {"raise", "nan"}, optional
        For targets outside ``[times[0], times[-1]]`` (ends included): refuse them (default),
        or return NaN in their rows.

    Returns
    -------
    numpy.ndarray
        Shape ``(M, 3)``: the readings at ``onto``, in the unit of ``values``.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or length, NaN or inf, times that are not strictly
        increasing, fewer than 4 samples, targets outside the span with ``outside="raise"``,
        or an unknown ``outside``.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.array([0.0, 0.01, 0.02, 0.03, 0.04])
    >>> values = np.stack([t, t**2, t**3], axis=1)
    >>> bool(np.allclose(resample(t, values, [0.015]), [[0.015, 0.015**2, 0.015**3]]))
    True
    """
    as_choice(outside, "outside", OUTSIDE)
    sample_times = as_times(times, "times")
    readings = as_vectors(values, "values")
    require_same_rows(sample_times, readings, ("times", "values"))
    targets = as_times(onto, "onto")
    if sample_times.size < _MINIMUM_SPLINE_SAMPLES:
        raise ValueError(
            f"Resampling needs at least {_MINIMUM_SPLINE_SAMPLES} samples for a cubic spline, "
            f"got {sample_times.size}."
        )
    require_increasing(sample_times, "times")
    beyond = (targets < sample_times[0]) | (targets > sample_times[-1])
    if outside == "raise" and beyond.any():
        first = int(np.argmax(beyond))
        raise ValueError(
            f"`onto` has {int(beyond.sum())} time(s) outside the sampled span "
            f"[{float(sample_times[0])!r}, {float(sample_times[-1])!r}] of `times`, the first at "
            f"index {first} (t={float(targets[first])!r}); trim `onto`, or pass outside='nan' "
            "to get NaN there."
        )
    result = np.asarray(spline(sample_times, readings)(targets), dtype=np.float64)
    result[beyond] = np.nan  # the spline returns NaN there already; this makes it explicit
    return result


class ResampledSource:
    """A sensor resampled onto the reference's instants, chunk by chunk (module notes).

    Parameters
    ----------
    source : ChunkSource
        Chunks holding ``"reference"`` and ``"sensor"`` readings ``(m, 3)`` and their instants
        ``"time"`` and ``"sensor_time"`` ``(m,)``, finite, in one time unit; the sensor's
        instants strictly increasing, the reference's not decreasing.

    Attributes
    ----------
    names : tuple of str
        ``("reference", "sensor")``: the reference's readings and the sensor's at the same
        instants.
    rows_outside : int
        Rows of the last pass whose instant lies outside the sensor's sampled span, left out.
    """

    def __init__(self, source: ChunkSource) -> None:
        self.source = source
        self.names: tuple[str, ...] = ("reference", "sensor")
        self.rows_outside = 0

    def chunks(self, chunk_rows: int) -> Iterator[Chunk]:
        """One pass: the reference's rows inside the sensor's span, with the sensor at them."""
        self.rows_outside = 0
        times = np.empty(0)  # the sensor's samples held: instants and readings
        values = np.empty((0, 3))
        pending: list[Chunk] = []
        first_time: float | None = None
        last_target = -np.inf
        emitted = 0
        for chunk in self.source.chunks(chunk_rows):
            if chunk.rows == 0:
                continue
            sensor_times = chunk["sensor_time"]
            _require_increasing(sensor_times, times[-1] if len(times) else None, "sensor_time")
            targets = chunk["time"]
            _require_not_decreasing(targets, last_target)
            last_target = float(targets[-1])
            if first_time is None:
                first_time = float(sensor_times[0])
            times = np.concatenate([times, sensor_times])
            values = np.concatenate([values, chunk["sensor"]])
            pending.append(chunk)
            # A pending chunk is interpolated once SPLINE_HALO samples follow its last target.
            while pending:
                head = pending[0]
                after = np.searchsorted(times, head["time"][-1], side="right")
                if after + SPLINE_HALO > len(times):
                    break
                pending.pop(0)
                out = self._interpolate(head, times, values, first_time, inside_end=True)
                if out is not None:
                    yield Chunk(out, None, emitted)
                    emitted += len(out["reference"])
                # Keep the samples that later targets (never earlier) may need.
                keep = max(
                    np.searchsorted(times, head["time"][-1], side="left") - SPLINE_HALO - 1, 0
                )
                times, values = times[keep:], values[keep:]
        for head in pending:
            out = self._interpolate(head, times, values, first_time, inside_end=False)
            if out is not None:
                yield Chunk(out, None, emitted)
                emitted += len(out["reference"])

    def _interpolate(
        self,
        chunk: Chunk,
        times: NDArray[np.float64],
        values: NDArray[np.float64],
        first_time: float | None,
        *,
        inside_end: bool,
    ) -> dict[str, NDArray[np.float64]] | None:
        """The chunk's rows inside the span, with the sensor at their instants; None if none."""
        targets = chunk["time"]
        inside = targets >= (np.inf if first_time is None else first_time)
        if not inside_end:  # the recording has ended: the span ends at the last sample
            inside &= targets <= times[-1]
        self.rows_outside += int(np.count_nonzero(~inside))
        if not inside.any():
            return None
        if len(times) < _MINIMUM_SPLINE_SAMPLES:
            raise ValueError(
                f"Resampling needs at least {_MINIMUM_SPLINE_SAMPLES} samples of the sensor for "
                f"a cubic spline, got {len(times)}."
            )
        resampled = local_spline(times, values, targets[inside])
        return {"reference": chunk["reference"][inside], "sensor": resampled}


def _require_increasing(times: NDArray[np.float64], before: float | None, name: str) -> None:
    """Refuse sensor instants that repeat or go back, within a chunk or across chunks."""
    joined = times if before is None else np.concatenate([[before], times])
    steps = np.diff(joined)
    if (steps <= 0.0).any():
        raise ValueError(
            f"The sensor's times ({option(name)}) must be strictly increasing; sort the rows or "
            "drop repeated time stamps first."
        )


def _require_not_decreasing(times: NDArray[np.float64], before: float) -> None:
    """Refuse reference instants that go back: a recording is read in time order."""
    if times[0] < before or (np.diff(times) < 0.0).any():
        raise ValueError(
            f"The reference's times ({option('time')}) must not go back; sort the rows by time "
            "first."
        )
