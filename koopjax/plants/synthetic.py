"""A tiny analytic stand-in for the gripper: smooth, nonlinear, millimetre tips, no MuJoCo.

Used by demos, benchmarks and unit tests that need gripper-shaped data (9 tip coordinates in
mm, 2 duties in 0.20–0.35) quickly and deterministically; physics questions go to the MuJoCo
simulator (:class:`koopjax.plants.GripperSim`).
"""

from __future__ import annotations

import numpy as np


def synthetic_gripper_trajectory(rng: np.random.Generator, steps: int = 40, *, noise_mm: float = 0.0,
                                 hold: int = 1):
    """Tips of three fingers whose bend relaxes nonlinearly toward a duty-dependent target.

    Args:
      rng: NumPy generator (explicit randomness).
      steps: number of input steps ``T``.
      noise_mm: standard deviation of additive Gaussian measurement noise, mm.
      hold: each random duty pair is held for this many steps.

    Returns:
      ``X (T + 1, 9)`` tips in mm (finger-major ``x, y, z``) and ``U (T, 2)`` duties; board 1
      drives fingers 1 and 3, board 2 finger 2.
    """
    U = np.repeat(rng.uniform(0.2, 0.35, (steps // hold + 1, 2)), hold, axis=0)[:steps]
    X = np.zeros((steps + 1, 9))
    bend = np.array([0.2, 0.3, 0.25])
    for t in range(steps + 1):
        X[t] = np.concatenate([[40 * np.cos(1.5 * b), 40 * np.sin(1.5 * b), -80 + 30 * b] for b in bend])
        if t < steps:
            target = np.array([U[t, 0], U[t, 1], U[t, 0]]) * 2.5
            bend = bend + 0.4 * (target - bend) + 0.05 * bend * (target - bend)
    if noise_mm:
        X = X + noise_mm * rng.normal(size=X.shape)
    return X, U
