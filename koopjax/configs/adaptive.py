"""Adaptive online ACD-EDMD beside the plain Alg. 1 refit, the offline prior and persistence.

The adaptive methods fit their prior on ``--train`` (the unloaded offline sets) and adapt it
online on the last ``N_T`` pairs of each evaluation trial; the settings are those chosen on
simulator seeds 1-3 by ``experiments/adaptive_study.py``. Model selection picks a row on
training trials and reports it on held-out ones.

Run: ``koopjax evaluate --config adaptive --data runs/online/raw --train runs/unloaded/filtered --out runs/adaptive``.
"""

from koopjax.evaluation.runner import base_config


def get_config():
    c = base_config()
    c.name = "adaptive"
    c.mode = "online"
    c.n_t = (3, 5, 10)
    c.methods = ("acd_edmd", "acd_edmd_prior", "acd_edmd_gated", "acd_edmd_kalman", "persistence")
    c.common_rows = True           # every N_T scored on the same steps, so N_T values compare fairly
    c.selection.enabled = True
    c.selection.held_out = 0.25
    return c
