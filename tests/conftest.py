"""Shared configuration of the magalign test suite.

Hypothesis runs with a deterministic profile: the same examples on every run and every machine,
so that a failure is reproducible and a pass is not luck. Set ``HYPOTHESIS_PROFILE`` to choose
another registered profile (e.g. ``thorough`` for a longer, still derandomised search).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "magalign",
    derandomize=True,
    deadline=None,
    max_examples=50,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "thorough",
    parent=settings.get_profile("magalign"),
    max_examples=1000,
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "magalign"))

# The paper's field magnitude (§3), nT.
FIELD_NT = 50_000.0


@pytest.fixture
def table1() -> np.ndarray:
    """The paper's Table 1 misalignment matrix, a fresh copy for each test."""
    return np.array([[0.8, 0.75, 0.55], [1.05, 0.95, 0.65], [0.3, 1.35, 0.45]])


@pytest.fixture
def field_nt() -> float:
    """The field magnitude of the paper's simulation, nT."""
    return FIELD_NT


@pytest.fixture
def planar_readings() -> np.ndarray:
    """Readings of a turn about the sensor's z axis only: every field direction in the xy-plane."""
    turn = np.linspace(0.0, 2.0 * np.pi, 60, endpoint=False)
    return FIELD_NT * np.stack([np.cos(turn), np.sin(turn), np.zeros_like(turn)], axis=1)


@pytest.fixture
def cone_readings() -> np.ndarray:
    """Readings of a turn about the z axis of a field inclined 60° to it: a cone, not a plane."""
    turn = np.linspace(0.0, 2.0 * np.pi, 60, endpoint=False)
    tilt = np.deg2rad(60.0)
    return FIELD_NT * np.stack(
        [
            np.sin(tilt) * np.cos(turn),
            np.sin(tilt) * np.sin(turn),
            np.full_like(turn, np.cos(tilt)),
        ],
        axis=1,
    )
