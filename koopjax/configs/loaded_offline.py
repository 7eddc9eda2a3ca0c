"""Loaded offline data (paper §V-A): grasps of objects 1, 2, 3 (4, 2, 2 trials), 26 samples each.

Run: ``koopjax simulate --config configs/loaded_offline.py --out runs/loaded``.
"""

import ml_collections

from koopjax.configs import sim as _sim


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.protocol = "loaded_offline"
    c.seed = 0
    c.threads = 2
    c.plate = "symmetric"
    c.trials = ((1, 4), (2, 2), (3, 2))   # (object id, number of grasps)
    c.samples = 26                         # rows per trial (25 inputs)
    c.lift_test = True                     # lift after the last sample; outcome in metadata
    c.hold_s = 3.0
    c.filter_window = 0
    c.policy = _sim.policy_block("random_steps")  # excites both boards across the range
    c.sim = _sim.sim_block()
    return c
