"""Load the real BROAD trials for the tests that check magalign on recordings nobody here made.

The trials are nine recordings of the Berlin Robust Orientation Estimation Assessment Dataset:
D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD—A Benchmark for Robust Inertial Orientation
Estimation", *Data* 6(7), 2021, doi:10.3390/data6070072, licensed CC BY 4.0. One IMU turned by
hand under optical motion capture; the files are not part of this repository. They are looked
for in the folder named by the environment variable ``MAGALIGN_BROAD_DATA`` if it is set, else in
``../shared/data/broad`` beside the repository; tests that need them are marked
:data:`requires_broad` and skip where the folder is absent.

The reference field of a trial is :math:`R(q_t)^\\top m_E`: the optical attitude :math:`q_t`
(rotating the IMU's frame into the room's ENU frame) applied backwards to the room's field
:math:`m_E`, the mean over the rows with a valid attitude of :math:`R(q_t)\\,m_t`.

Gaps: the cameras lose the markers on some rows, whose quaternion is NaN. Fits that need rows in
time order (the delay) should use :meth:`Trial.longest_valid_stretch`, a contiguous run of valid
rows; fits that do not care may pass ``trial.valid`` rows only.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy.spatial.transform import Rotation

#: The trials shipped in the shared folder, by their file-name prefix.
TRIALS = ("02", "05", "07", "09", "16", "21", "26", "29", "33")

#: Trials recorded under one calibration of the sensor (the source's observation): properties of
#: the hardware (delay, alignment to the optical frame) should agree between them.
SAME_CALIBRATION = ("02", "05", "07", "09", "16", "21", "29")


def _locate() -> Path | None:
    explicit = os.environ.get("MAGALIGN_BROAD_DATA")
    if explicit:
        folder = Path(explicit)
    else:
        folder = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
    if folder.is_dir() and any(folder.glob("*.mat")):
        return folder
    return None


#: The folder of the BROAD ``.mat`` files, or ``None`` where they are absent.
BROAD: Path | None = _locate()

requires_broad = pytest.mark.skipif(
    BROAD is None,
    reason=(
        "the BROAD trials are absent: put the .mat files in ../shared/data/broad beside the "
        "repository or name their folder in MAGALIGN_BROAD_DATA"
    ),
)


@dataclass(frozen=True)
class Trial:
    """One BROAD trial, in magalign's units.

    Attributes
    ----------
    name : str
        The file name without its extension.
    magnetometer : ndarray, shape (N, 3)
        Magnetometer readings in the IMU's frame, nT (the file stores µT).
    gyroscope : ndarray, shape (N, 3)
        Angular rate in the IMU's frame, rad/s.
    quaternion : ndarray, shape (N, 4)
        Optical attitude as w, x, y, z, rotating the IMU's frame into the room's ENU frame; NaN
        rows where the cameras lost the markers.
    rate_hz : float
        Sampling rate of the stream, Hz (285.714).
    movement : ndarray, shape (N,), bool
        The dataset's flag of rows in motion.
    """

    name: str
    magnetometer: np.ndarray
    gyroscope: np.ndarray
    quaternion: np.ndarray
    rate_hz: float
    movement: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """Rows with a finite quaternion, shape (N,), bool."""
        return np.all(np.isfinite(self.quaternion), axis=1)

    def _rotations(self) -> Rotation:
        q = self.quaternion[self.valid]
        return Rotation.from_quat(q[:, [1, 2, 3, 0]])  # scipy's order is x, y, z, w

    def room_field(self) -> np.ndarray:
        """The room's field :math:`m_E`, shape (3,), nT: mean of :math:`R(q_t) m_t`, valid rows."""
        rotated = self._rotations().apply(self.magnetometer[self.valid])
        return np.asarray(rotated.mean(axis=0))

    def reference_field(self) -> np.ndarray:
        """The reference :math:`R(q_t)^\\top m_E` in the IMU's frame, shape (N, 3), nT.

        Rows without a valid attitude are NaN.
        """
        out = np.full_like(self.magnetometer, np.nan)
        out[self.valid] = self._rotations().apply(self.room_field(), inverse=True)
        return out

    def longest_valid_stretch(self) -> slice:
        """The longest contiguous run of rows with a valid attitude, as a slice."""
        valid = np.concatenate([[False], self.valid, [False]])
        edges = np.flatnonzero(np.diff(valid.astype(np.int8)))
        starts, stops = edges[0::2], edges[1::2]
        if starts.size == 0:
            raise ValueError(f"trial {self.name} has no row with a valid attitude")
        best = int(np.argmax(stops - starts))
        return slice(int(starts[best]), int(stops[best]))


def trial_path(number: str) -> Path:
    """The ``.mat`` file of the trial whose name starts with ``number`` (e.g. ``"02"``)."""
    if BROAD is None:
        raise FileNotFoundError("the BROAD trials are absent (see tests/broad.py)")
    matches = sorted(BROAD.glob(f"{number}_*.mat"))
    if len(matches) != 1:
        raise FileNotFoundError(f"expected one BROAD trial {number}_*.mat, found {len(matches)}")
    return matches[0]


@functools.cache
def load_trial(number: str) -> Trial:
    """Load a BROAD trial by its number (e.g. ``"02"``), cached for the session."""
    path = trial_path(number)
    data = scipy.io.loadmat(path)
    arrays = {
        key: np.ascontiguousarray(data[key], dtype=float)
        for key in ("imu_mag", "imu_gyr", "opt_quat")
    }
    for value in arrays.values():
        value.setflags(write=False)
    movement = np.asarray(data["movement"]).reshape(-1).astype(bool)
    movement.setflags(write=False)
    magnetometer = arrays["imu_mag"] * 1000.0  # µT -> nT
    magnetometer.setflags(write=False)
    return Trial(
        name=path.stem,
        magnetometer=magnetometer,
        gyroscope=arrays["imu_gyr"],
        quaternion=arrays["opt_quat"],
        rate_hz=float(np.asarray(data["sampling_rate"]).reshape(-1)[0]),
        movement=movement,
    )
