"""Shared fixtures for the BRDF tests: strict floating point and model configurations."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(autouse=True)
def strict_floating_point():
    """Overflow, division by zero and invalid operations are errors; underflow to 0 is fine."""
    with np.errstate(over="raise", divide="raise", invalid="raise", under="ignore"):
        yield
