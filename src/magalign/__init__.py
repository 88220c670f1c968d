"""magalign: calibrate arrays of three-axis magnetometers.

Estimate the misalignment between sensors from a recording of the array turned in a uniform
field, and correct the data: ``reference ≈ H @ sensor (+ offset)``.

>>> import magalign as ma
>>> sim = ma.simulate(2000, noise=1.0, rng=0)
>>> fit = ma.fit_alignment(sim.reference, sim.sensor)
>>> corrected = fit.apply(sim.sensor)

The package is layered, lowest first (``docs/architecture.md``): the core (errors, units,
models, rotation), :mod:`~magalign.reductions`, :mod:`~magalign.calibration`,
:mod:`~magalign.estimators` (with resampling, gradients, simulation, the field model),
:mod:`~magalign.autopilots` (how ArduPilot and PX4 correct a compass; exports to their
parameters), :mod:`~magalign.io` (tables and drone logs), then the report, figures, demo and
:mod:`~magalign.cli`.
"""

import magalign.report  # noqa: F401  (registers the summaries of the results)
from magalign import attitude
from magalign._version import __version__
from magalign.autopilots.export import export_parameters
from magalign.autopilots.mounting import find_mounting
from magalign.calibration import (
    Alignment,
    ArrayCalibration,
    BodyAlignment,
    DelayFit,
    Intrinsic,
    RobustFit,
    load,
    save,
)
from magalign.errors import CalibrationWarning, DegenerateDataError, FitError, MisfitWarning
from magalign.estimators import (
    crlb,
    fit_alignment,
    fit_alignment_robust,
    fit_array,
    fit_delay,
    fit_intrinsic,
    fit_intrinsic_robust,
    solve_alignment,
)
from magalign.estimators.attitude_reference import fit_to_attitude
from magalign.estimators.chain import chain_rotations, rotation_difference
from magalign.estimators.consistency import compare_compasses, compare_headings
from magalign.estimators.gravity import DipCheck, check_dip
from magalign.estimators.gyroscope_reference import fit_to_gyroscope
from magalign.estimators.references import (
    AttitudeReference,
    GyroscopeReference,
    MagnetometerReference,
    fit_to_reference,
)
from magalign.gradient import baseline_gradients, gradient_tensor, uniform_gradient_rms
from magalign.imu_simulation import ImuSimulation, simulate_imu
from magalign.io import Recording, read_sensors
from magalign.io.logs import read_log
from magalign.models import PARAMETER_NAMES
from magalign.online import OnlineAlignment, OnlineIntrinsic
from magalign.resample import resample
from magalign.rotation import euler_to_matrix, matrix_to_euler, nearest_rotation
from magalign.simulation import (
    TABLE1_MATRIX,
    Simulation,
    SimulationTruth,
    simulate,
    simulate_array,
    simulate_turning,
)

__all__ = [
    "PARAMETER_NAMES",
    "TABLE1_MATRIX",
    "Alignment",
    "ArrayCalibration",
    "AttitudeReference",
    "BodyAlignment",
    "CalibrationWarning",
    "DegenerateDataError",
    "DelayFit",
    "DipCheck",
    "FitError",
    "GyroscopeReference",
    "ImuSimulation",
    "Intrinsic",
    "MagnetometerReference",
    "MisfitWarning",
    "OnlineAlignment",
    "OnlineIntrinsic",
    "Recording",
    "RobustFit",
    "Simulation",
    "SimulationTruth",
    "__version__",
    "attitude",
    "baseline_gradients",
    "chain_rotations",
    "check_dip",
    "compare_compasses",
    "compare_headings",
    "crlb",
    "euler_to_matrix",
    "export_parameters",
    "find_mounting",
    "fit_alignment",
    "fit_alignment_robust",
    "fit_array",
    "fit_delay",
    "fit_intrinsic",
    "fit_intrinsic_robust",
    "fit_to_attitude",
    "fit_to_gyroscope",
    "fit_to_reference",
    "gradient_tensor",
    "load",
    "matrix_to_euler",
    "nearest_rotation",
    "read_log",
    "read_sensors",
    "resample",
    "rotation_difference",
    "save",
    "simulate",
    "simulate_array",
    "simulate_imu",
    "simulate_turning",
    "solve_alignment",
    "uniform_gradient_rms",
]
