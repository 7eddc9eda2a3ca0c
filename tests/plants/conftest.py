"""Shared simulator fixtures (one compiled model per test module keeps the folder fast)."""

import pytest

from koopjax.plants.params import SimParams
from koopjax.plants.sim import GripperSim


@pytest.fixture(scope="module")
def sim():
    """Default simulator, noise-free mocap (tests read truth where they need it)."""
    s = GripperSim(noise_mm=0.0)
    yield s
    s.close()


@pytest.fixture(scope="module")
def wide_sim():
    """Simulator whose duty clamp is opened to [0, 1], to reach the deadband and saturation."""
    s = GripperSim(SimParams(duty_range=(0.0, 1.0)), noise_mm=0.0)
    yield s
    s.close()
