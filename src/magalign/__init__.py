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
from magalign.calibration import PARAMETER_NAMES, Alignment, load, save
from magalign.errors import CalibrationWarning, DegenerateDataError, FitError
from magalign.io import Recording, read_sensors
from magalign.rotation import euler_to_matrix, matrix_to_euler, nearest_rotation
from magalign.simulation import TABLE1_MATRIX, Simulation, SimulationTruth, simulate

__all__ = [
    "PARAMETER_NAMES",
    "TABLE1_MATRIX",
    "Alignment",
    "CalibrationWarning",
    "DegenerateDataError",
    "FitError",
    "Recording",
    "Simulation",
    "SimulationTruth",
    "__version__",
    "euler_to_matrix",
    "fit_alignment",
    "load",
    "matrix_to_euler",
    "nearest_rotation",
    "read_sensors",
    "save",
    "simulate",
    "solve_alignment",
]
