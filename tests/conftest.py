"""Shared fixtures for the foundation tests (issue 2).

Every random number is seeded: NumPy generators take fixed seeds and hypothesis runs
derandomized (its examples are a fixed function of the test), so a failure reproduces.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

import minattention  # noqa: F401  (enables float64 before any array is made)

settings.register_profile(
    "minattention",
    derandomize=True,
    deadline=None,
    max_examples=40,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("minattention")


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, seeded generator per test."""
    return np.random.default_rng(20240611)
