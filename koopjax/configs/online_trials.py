"""Online-learning data (paper §V-A): 8 repeated grasps of object 1 under an input policy.

The default policy closes the fingers with a noisy ramp across the usable PWM range; switch
with ``--config.policy.kind=random_steps`` (then ``low``/``high``/``hold_samples`` apply) or
``sine`` (``mean``/``amplitude``/``period_s``/``phase_deg``).

Run: ``koopjax simulate --config configs/online_trials.py --out runs/online``.
"""

import ml_collections

from koopjax.configs import sim as _sim


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.protocol = "online_trials"
    c.seed = 0
    c.threads = 2
    c.plate = "symmetric"
    c.object_id = 1
    c.n_trials = 8
    c.samples = 26
    c.lift_test = True
    c.hold_s = 3.0
    c.filter_window = 0
    c.policy = _sim.policy_block("ramp")  # a noisy closing ramp over the usable range
    c.sim = _sim.sim_block()
    return c
