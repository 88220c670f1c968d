"""Inline SVG plots drawn from numpy: lines against sample, and histograms.

SVG written here is seen without any script and weighs a few tens of kilobytes per figure; the
data it draws are decimated (:func:`decimate`) while every statistic is taken on the full data.
"""

from __future__ import annotations

import math
from html import escape

import numpy as np
from numpy.typing import NDArray

__all__ = ["COLOURS", "DISPLAY_POINTS", "decimate", "histogram_svg", "line_svg"]

DISPLAY_POINTS = 800
"""Points drawn per line at most: more than a figure's width in pixels, so nothing is lost."""

COLOURS = ("#d62728", "#2ca02c", "#1f77b4", "#ff7f0e", "#9467bd", "#7f7f7f")

_WIDTH, _HEIGHT, _LEFT, _RIGHT, _TOP, _BOTTOM = 720, 220, 64, 12, 22, 30


def decimate(count: int, points: int = DISPLAY_POINTS) -> tuple[NDArray[np.int64], int]:
    """Indices of every ``step``-th of ``count`` rows, at most ``points`` of them, and ``step``."""
    step = max(1, math.ceil(count / points))
    return np.arange(0, count, step, dtype=np.int64), step


def _tick_text(value: float) -> str:
    """A tick's label: whole numbers in full (50000, not 5e+04), others to four digits."""
    if value == round(value) and abs(value) < 1e7:
        return f"{value:.0f}"
    return f"{value:.4g}"


def _ticks(low: float, high: float) -> list[float]:
    if not high > low:
        return [low]
    raw = (high - low) / 6.0  # a step of 1, 2 or 5 at least this: three to seven ticks
    magnitude = 10.0 ** math.floor(math.log10(raw))
    step = min((m * magnitude for m in (1, 2, 5, 10) if m * magnitude >= raw), default=raw)
    first = math.ceil(low / step) * step
    return [first + k * step for k in range(int((high - first) / step) + 1)]


def _range(values: list[NDArray[np.float64]]) -> tuple[float, float]:
    finite = [v[np.isfinite(v)] for v in values]
    finite = [v for v in finite if v.size]
    if not finite:
        return 0.0, 1.0
    low = float(min(v.min() for v in finite))
    high = float(max(v.max() for v in finite))
    if high == low:
        low, high = low - 1.0, high + 1.0
    pad = 0.05 * (high - low)
    return low - pad, high + pad


def _frame(
    element_id: str,
    title: str,
    xlabel: str,
    ylabel: str,
    x: tuple[float, float],
    y: tuple[float, float],
) -> list[str]:
    """The SVG's opening, axes, ticks and labels."""
    width, height = _WIDTH - _LEFT - _RIGHT, _HEIGHT - _TOP - _BOTTOM
    parts = [
        f'<svg id="{escape(element_id)}" class="plot" '
        f'viewBox="0 0 {_WIDTH} {_HEIGHT}" role="img" aria-label="{escape(title)}">',
        f'<text x="{_LEFT}" y="14" class="title">{escape(title)}</text>',
        f'<rect x="{_LEFT}" y="{_TOP}" width="{width}" height="{height}" class="axes"/>',
    ]
    for tick in _ticks(*y):
        py = _TOP + height * (y[1] - tick) / (y[1] - y[0])
        parts.append(
            f'<line x1="{_LEFT}" x2="{_LEFT + width}" y1="{py:.1f}" y2="{py:.1f}" class="grid"/>'
            f'<text x="{_LEFT - 4}" y="{py + 4:.1f}" class="tick" text-anchor="end">'
            f"{_tick_text(tick)}</text>"
        )
    for tick in _ticks(*x):
        px = _LEFT + width * (tick - x[0]) / (x[1] - x[0])
        parts.append(
            f'<text x="{px:.1f}" y="{_TOP + height + 14}" class="tick" text-anchor="middle">'
            f"{_tick_text(tick)}</text>"
        )
    parts.append(
        f'<text x="{_LEFT + width / 2}" y="{_HEIGHT - 2}" class="label" text-anchor="middle">'
        f"{escape(xlabel)}</text>"
        f'<text x="12" y="{_TOP + height / 2}" class="label" text-anchor="middle" '
        f'transform="rotate(-90 12 {_TOP + height / 2})">{escape(ylabel)}</text>'
    )
    return parts


def _legend(names: list[str], colours: list[str], dashed: list[bool]) -> list[str]:
    parts, x = [], _WIDTH - _RIGHT - 8
    for name, colour, dash in reversed(list(zip(names, colours, dashed, strict=True))):
        x -= 9 * len(name) + 26
        style = ' stroke-dasharray="4 3"' if dash else ""
        parts.append(
            f'<line x1="{x}" x2="{x + 16}" y1="10" y2="10" stroke="{colour}" '
            f'stroke-width="2"{style}/>'
            f'<text x="{x + 20}" y="14" class="tick">{escape(name)}</text>'
        )
    return parts


def line_svg(
    element_id: str,
    title: str,
    x: NDArray[np.float64],
    lines: list[tuple[str, NDArray[np.float64]]],
    *,
    xlabel: str = "sample",
    ylabel: str = "",
    dashed: tuple[str, ...] = (),
) -> str:
    """An SVG of ``lines`` (name, values ``(M,)``) against ``x`` ``(M,)``, already decimated.

    A line whose name is in ``dashed`` is drawn dashed (an expected value, say).
    """
    xr = _range([x])
    yr = _range([values for _, values in lines])
    parts = _frame(element_id, title, xlabel, ylabel, xr, yr)
    width, height = _WIDTH - _LEFT - _RIGHT, _HEIGHT - _TOP - _BOTTOM
    colours = [COLOURS[k % len(COLOURS)] for k in range(len(lines))]
    for (name, values), colour in zip(lines, colours, strict=True):
        px = _LEFT + width * (x - xr[0]) / (xr[1] - xr[0])
        py = _TOP + height * (yr[1] - values) / (yr[1] - yr[0])
        keep = np.isfinite(px) & np.isfinite(py)
        points = " ".join(f"{a:.0f},{b:.1f}" for a, b in zip(px[keep], py[keep], strict=True))
        style = ' stroke-dasharray="4 3"' if name in dashed else ""
        parts.append(
            f'<polyline fill="none" stroke="{colour}" stroke-width="1"{style} points="{points}"/>'
        )
    parts += _legend([n for n, _ in lines], colours, [n in dashed for n, _ in lines])
    parts.append("</svg>")
    return "".join(parts)


def histogram_svg(
    element_id: str,
    title: str,
    series: list[tuple[str, NDArray[np.float64]]],
    *,
    xlabel: str = "",
    bins: int = 60,
) -> str:
    """An SVG of the histograms of ``series`` (name, values ``(N,)``, the full data) on shared bins.

    The bins span the 0.5th to 99.5th percentile of the last series (the residual after
    calibration), widened threefold: before calibration the residual is mostly the offset,
    tens of times wider, and shared bins over both would show the result as one bar. The share
    of each series' rows outside the bins is given in its legend; counts are normalised to each
    series' own total.
    """
    finite = [values[np.isfinite(values)] for _, values in series]
    last = finite[-1] if finite and finite[-1].size else np.zeros(1)
    low, high = (float(v) for v in np.percentile(last, [0.5, 99.5]))
    if not high > low:
        low, high = low - 1.0, high + 1.0
    middle, half = (low + high) / 2.0, 1.5 * (high - low)
    low, high = middle - half, middle + half
    edges = np.linspace(low, high, bins + 1)
    densities = [np.histogram(v, bins=edges)[0] / max(v.size, 1) for v in finite]
    top = max((float(d.max()) for d in densities), default=1.0) or 1.0
    parts = _frame(element_id, title, xlabel, "share of rows", (low, high), (0.0, 1.05 * top))
    width, height = _WIDTH - _LEFT - _RIGHT, _HEIGHT - _TOP - _BOTTOM
    colours = [COLOURS[k % len(COLOURS)] for k in range(len(series))]
    for density, colour in zip(densities, colours, strict=True):
        px = _LEFT + width * (edges - low) / (high - low)
        py = _TOP + height * (1.0 - density / (1.05 * top))
        points = [f"{px[0]:.1f},{_TOP + height}"]
        for k, value in enumerate(py):
            points.append(f"{px[k]:.1f},{value:.1f} {px[k + 1]:.1f},{value:.1f}")
        points.append(f"{px[-1]:.1f},{_TOP + height}")
        parts.append(
            f'<polyline fill="{colour}" fill-opacity="0.25" stroke="{colour}" '
            f'points="{" ".join(points)}"/>'
        )
    names = []
    for (name, _), values in zip(series, finite, strict=True):
        outside = float(np.mean((values < low) | (values > high))) if values.size else 0.0
        names.append(f"{name} ({100 * outside:.0f}% outside)" if outside >= 0.005 else name)
    parts += _legend(names, colours, [False] * len(series))
    parts.append("</svg>")
    return "".join(parts)
