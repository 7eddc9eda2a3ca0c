"""Pure-NumPy finger kinematics of the simulated gripper, for designing desired trajectories.

The simulator's finger is a chain of ``n_links`` equal links; with equal joint angles (what a
uniform pressure moment gives without gravity or contact) its tip traces a polygonal arc.
These helpers map bending angles, pressures or steady duties to tip positions in the plate
frame (mm; origin at the centre of the plate's lower face, z up, so tips have z < 0), without
MuJoCo. They ignore gravity (a few mm at large bends) and contact, so they describe the free,
unloaded fingers; a controller's "close the fingers" target is its own design on top.

Example::

    from koopjax.plants.kinematics import steady_tips_mm
    target = steady_tips_mm([0.30, 0.30], plate="symmetric")   # (9,) x1, y1, z1, ..., z3
"""

from __future__ import annotations

import math

import numpy as np

from koopjax.plants.params import BOARD_OF_FINGER, PLATES, SimParams, free_tip_angle_deg


def _plate(plate):
    return PLATES[plate] if isinstance(plate, str) else plate


def tips_from_angles_mm(tip_angles_deg, plate="symmetric", params: SimParams | None = None) -> np.ndarray:
    """Tip positions of fingers bent by ``tip_angles_deg`` (``(3,)``, sum of joint angles).

    Returns:
      ``(9,)`` tips ``[x1, y1, z1, ..., z3]`` in mm, plate frame.
    """
    params = params or SimParams()
    plate = _plate(plate)
    f = params.finger
    out = []
    for i, ang in enumerate(np.asarray(tip_angles_deg, dtype=float).reshape(3)):
        per = math.radians(ang) / f.n_links
        theta = per * np.arange(1, f.n_links + 1)  # direction of link k after joints 0..k
        inward = f.link_length_mm * np.sin(theta).sum()
        down = f.link_length_mm * np.cos(theta).sum()
        mx, my = plate.mounts_mm[i]
        dx, dy = plate.bend_dirs[i]
        n = math.hypot(dx, dy)
        out += [mx + inward * dx / n, my + inward * dy / n, -down]
    return np.array(out)


def tips_from_pressures_mm(board_pressures_kpa, plate="symmetric", params: SimParams | None = None) -> np.ndarray:
    """Free-bending tips at steady board pressures ``(2,)`` kPa (board 1: fingers 1, 3)."""
    params = params or SimParams()
    p = np.asarray(board_pressures_kpa, dtype=float).reshape(2)
    angles = free_tip_angle_deg(params.finger, p[list(BOARD_OF_FINGER)])
    return tips_from_angles_mm(angles, plate, params)


def steady_tips_mm(duty, plate="symmetric", params: SimParams | None = None) -> np.ndarray:
    """Free-bending tips once the pressures settle under constant pressurising duties ``(2,)``."""
    params = params or SimParams()
    return tips_from_pressures_mm(params.pneumatic.stall_pressure_kpa(np.asarray(duty, dtype=float)), plate, params)


def rest_tips_mm(plate="symmetric", params: SimParams | None = None) -> np.ndarray:
    """Straight (unpressurised) fingertips, ``(9,)`` mm."""
    return tips_from_angles_mm(np.zeros(3), plate, params)
