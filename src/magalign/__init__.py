"""magalign: calibrate arrays of three-axis magnetometers.

Estimate the misalignment between sensors from a recording of the array turned in a uniform
field, and correct the data: ``reference ≈ H @ sensor (+ offset)``.

>>> import magalign as ma
>>> sim = ma.simulate(2000, noise=1.0, rng=0)
>>> fit = ma.fit_alignment(sim.reference, sim.sensor)
>>> corrected = fit.apply(sim.sensor)
"""

from magalign._version import __version__
from magalign.align import fit_alignment, solve_alignment
from magalign.array import ArrayCalibration, fit_array
from magalign.bound import crlb
from magalign.calibration import PARAMETER_NAMES, Alignment, Intrinsic, load, save
from magalign.errors import CalibrationWarning, DegenerateDataError, FitError
from magalign.gradient import baseline_gradients, gradient_tensor, uniform_gradient_rms
from magalign.intrinsic import fit_intrinsic
from magalign.io import Recording, read_sensors
from magalign.rotation import euler_to_matrix, matrix_to_euler, nearest_rotation
from magalign.simulation import (
    TABLE1_MATRIX,
    Simulation,
    SimulationTruth,
    simulate,
    simulate_array,
    simulate_turning,
)
from magalign.timing import DelayFit, fit_delay, resample

__all__ = [
    "PARAMETER_NAMES",
    "TABLE1_MATRIX",
    "Alignment",
    "ArrayCalibration",
    "CalibrationWarning",
    "DegenerateDataError",
    "DelayFit",
    "FitError",
    "Intrinsic",
    "Recording",
    "Simulation",
    "SimulationTruth",
    "__version__",
    "baseline_gradients",
    "crlb",
    "euler_to_matrix",
    "fit_alignment",
    "fit_array",
    "fit_delay",
    "fit_intrinsic",
    "gradient_tensor",
    "load",
    "matrix_to_euler",
    "nearest_rotation",
    "read_sensors",
    "resample",
    "save",
    "simulate",
    "simulate_array",
    "simulate_turning",
    "solve_alignment",
    "uniform_gradient_rms",
]
