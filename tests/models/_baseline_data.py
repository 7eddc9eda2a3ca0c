"""Gripper-shaped test data for the baseline-model tests (the project's synthetic plant)."""

from __future__ import annotations

import numpy as np

from koopjax.plants.synthetic import synthetic_gripper_trajectory


def gripper_like(T: int, seed: int = 0, noise_mm: float = 0.05):
    """``X (T+1, 9)`` tips in mm and ``U (T, 2)`` duties, inputs held for 3 steps, seeded."""
    return synthetic_gripper_trajectory(np.random.default_rng(seed), T, noise_mm=noise_mm,
                                        hold=3)
