"""Shared fixtures: float64 on demand, seeded generators, gripper-like trajectories.

Each test process is pinned to one core before JAX starts (an xdist worker to its own core).
XLA's CPU runtime with jax 0.10.2 can hang on a 2-core machine when a vmapped sweep's
thread-pool task is never run (README, *Limitations*); with one core per process the pool
has a single thread and the hang does not occur. Set ``KOOPJAX_TEST_ALL_CORES=1`` to opt out.
"""

import os

if hasattr(os, "sched_setaffinity") and not os.environ.get("KOOPJAX_TEST_ALL_CORES"):
    _cores = sorted(os.sched_getaffinity(0))
    _worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    _index = int(_worker[2:]) if _worker[2:].isdigit() else 0
    os.sched_setaffinity(0, {_cores[_index % len(_cores)]})

import jax  # noqa: E402  (after the affinity, which XLA reads when it starts)
import numpy as np  # noqa: E402
import pytest  # noqa: E402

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
