"""Shared fixtures: float64 on demand, seeded generators, gripper-like trajectories."""

import jax
import numpy as np
import pytest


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
    """A smooth nonlinear 3-finger-like trajectory: tips in mm, duties in [0.2, 0.35].

    ``z_i`` relaxes toward a duty-dependent bend; ``x_i``, ``y_i`` follow the arc.
    """
    U = rng.uniform(0.2, 0.35, (T, 2))
    X = np.zeros((T + 1, 9))
    bend = np.array([0.2, 0.3, 0.25])
    for t in range(T + 1):
        X[t] = np.concatenate([[40 * np.cos(1.5 * b), 40 * np.sin(1.5 * b), -80 + 30 * b] for b in bend])
        if t < T:
            target = np.array([U[t, 0], U[t, 1], U[t, 0]]) * 2.5
            bend = bend + 0.4 * (target - bend) + 0.05 * bend * (target - bend)
    return X + noise * rng.normal(size=X.shape), U


@pytest.fixture
def trajectory(rng):
    return gripper_like_trajectory(rng)
