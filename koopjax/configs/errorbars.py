"""The paper's prediction-accuracy figure: online one-step MSE, mean ± 1σ over the 8 online
trials, for ACD-EDMD, SINDy and LSTM at N_T = 3, 5, 10 (plus the persistence floor).

Run: ``koopjax evaluate --config errorbars --data runs/online/raw --out runs/errorbars``.
"""

from koopjax.evaluation.runner import base_config


def get_config():
    c = base_config()
    c.name = "errorbars"
    c.mode = "online"
    c.n_t = (3, 5, 10)
    c.methods = ("acd_edmd", "sindy", "lstm", "persistence")
    return c
