"""Fixtures for the baseline-model tests: float64 switch and gripper-like synthetic data."""

from __future__ import annotations

import jax
import numpy as np
import pytest


@pytest.fixture
def x64():
    """Runs a test with float64 enabled, restoring the previous setting afterwards."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", previous)


def gripper_like(T: int, seed: int = 0, noise_mm: float = 0.05):
    """Synthetic 3-finger trajectories: ``X (T+1, 9)`` tip positions in mm, ``U (T, 2)`` duty.

    Each finger's bend angle follows a first-order lag toward an angle set by its board's duty
    cycle (board 1 drives fingers 1 and 3, board 2 finger 2); tips move on circles in their
    bending planes (120° apart). Inputs are piecewise constant in [0.2, 0.35].
    """
    rng = np.random.default_rng(seed)
    hold = rng.integers(2, 6, size=T)
    U = np.empty((T, 2))
    t = 0
    while t < T:
        U[t:t + hold[t]] = rng.uniform(0.2, 0.35, size=2)
        t += hold[t]
    theta = np.zeros((T + 1, 3))
    board = np.array([0, 1, 0])
    for k in range(T):
        target = 1.2 * (U[k, board] - 0.2) / 0.15
        theta[k + 1] = 0.75 * theta[k] + 0.25 * target
    phi = np.deg2rad([90.0, 210.0, 330.0])
    length, radius = 80.0, 30.0
    r = radius - length * np.sin(theta)
    X = np.stack([r * np.cos(phi), r * np.sin(phi), -length * np.cos(theta)], axis=-1)
    X = X.reshape(T + 1, 9) + noise_mm * rng.standard_normal((T + 1, 9))
    return X, U
