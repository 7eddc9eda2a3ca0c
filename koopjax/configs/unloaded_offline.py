"""Unloaded offline data (paper §V-A): 32 sets of constant PWM, 16 s each at 2 Hz, no object.

Run: ``koopjax simulate --config configs/unloaded_offline.py --out runs/unloaded``
(writes ``raw/`` and the moving-average filtered ``filtered/`` datasets).
"""

import ml_collections

from koopjax.configs import sim as _sim


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.protocol = "unloaded_offline"
    c.seed = 0
    c.threads = 2
    c.plate = "symmetric"
    c.n_sets = 32                  # half pressurise, half depressurise
    c.duration_s = 16.0            # per set -> 33 rows at 2 Hz
    c.duty_design = "grid"         # "grid" over the usable range, or "random"
    c.preinflate_duty = 0.35       # depressurising sets start at this duty's steady pressure
    c.filter_window = 5            # moving average applied as a separate step (0: none)
    c.sim = _sim.sim_block()
    return c
