"""Shared fixtures: float64 on demand, seeded generators, gripper-like trajectories.

Test processes run on every core, as users' processes do (no affinity pinning): the XLA
thread-pool deadlock that once made pinning necessary is prevented in the code and guarded by
``tests/core/test_lapack_hlo.py`` and ``tests/evaluation/test_no_hang.py``.
"""

import jax
import numpy as np
import pytest

from koopjax.plants.synthetic import synthetic_gripper_trajectory


@pytest.fixture
def x64():
    """Runs a test in float64 and restores the previous setting afterwards."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def gripper_like_trajectory(rng, T=40, noise=0.0):
    """Gripper-shaped data (tips in mm, duties in [0.2, 0.35]); see ``synthetic_gripper_trajectory``."""
    return synthetic_gripper_trajectory(rng, T, noise_mm=noise)


@pytest.fixture
def trajectory(rng):
    return gripper_like_trajectory(rng)
