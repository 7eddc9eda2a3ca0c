"""Paper Table I: one-step MSE per finger and coordinate, offline and online.

The offline rows fit once on a training dataset (``--train``: unloaded or loaded offline
data) and predict the evaluation trials (``--data``: the online grasps); the online rows
refit every step on the last ``N_T`` pairs of the evaluation trials.

Run: ``koopjax evaluate --config table1 --data runs/online/raw --train runs/unloaded/filtered --out runs/t1``.
"""

from koopjax.evaluation.runner import base_config


def get_config():
    c = base_config()
    c.name = "table1"
    c.mode = "both"
    c.n_t = (5,)                   # the paper does not state N_T for Table I's online rows
    c.methods = ("acd_edmd", "sindy", "lstm", "edmdc", "persistence")
    c.methods += ("acd_edmd_prior", "acd_edmd_gated", "acd_edmd_kalman")  # adaptive rows, prior fitted on --train
    return c
