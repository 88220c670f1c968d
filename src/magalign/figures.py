"""Figures of calibration results (matplotlib, imported only when a figure is drawn)."""

from __future__ import annotations

import os

import numpy as np
from numpy.typing import NDArray

from magalign._atomic import atomic_path

__all__ = ["plot_differences"]


def plot_differences(
    before: NDArray[np.float64],
    after: NDArray[np.float64],
    path: str | os.PathLike[str],
    *,
    title: str = "Differences reference − sensor before and after alignment",
    unit: str = "nT",
) -> None:
    """Draw the paper's Figure 3: per-component differences before and after correction.

    One row of panels per component (x, y, z); the left column shows ``reference - sensor``
    before correction, the right one ``reference - corrected sensor``, over the sample index.
    The two columns have their own scales: after correction the differences are at the noise
    level, several orders of magnitude below.

    Parameters
    ----------
    before, after : numpy.ndarray
        Differences of shape ``(N, 3)``, in ``unit``.
    path : str or os.PathLike
        PNG file to write (atomically).
    title : str, optional
        Figure title.
    unit : str, optional
        Unit of the differences, for the axis labels.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    index = np.arange(before.shape[0])
    figure, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True, constrained_layout=True)
    for component, name in enumerate("xyz"):
        for column, (values, label, colour) in enumerate(
            ((before, "before correction", "tab:red"), (after, "after correction", "tab:blue"))
        ):
            axis = axes[component, column]
            axis.plot(index, values[:, component], lw=0.6, color=colour)
            rms = float(np.sqrt(np.mean(values[:, component] ** 2)))
            axis.set_title(f"{name}: {label} (RMS {rms:.3g} {unit})", fontsize=9)
            axis.set_ylabel(f"Δ{name} ({unit})")
            axis.grid(alpha=0.3)
    for axis in axes[-1]:
        axis.set_xlabel("sample index")
    figure.suptitle(title)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, dpi=110, format="png")
    plt.close(figure)
