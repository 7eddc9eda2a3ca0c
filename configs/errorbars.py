"""The paper's prediction-accuracy figure: online one-step MSE, mean ± 1σ over the 8 online
trials, for ACD-EDMD, SINDy and LSTM at N_T = 3, 5, 10 (plus the persistence floor).

Run: ``koopjax evaluate --config errorbars --data runs/online/raw --out runs/errorbars``.
"""

import importlib.util
import pathlib

_spec = importlib.util.spec_from_file_location("koopjax_eval_base", pathlib.Path(__file__).with_name("_evaluation.py"))
_base = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_base)


def get_config():
    c = _base.base_config()
    c.name = "errorbars"
    c.mode = "online"
    c.n_t = (3, 5, 10)
    c.methods = ("acd_edmd", "sindy", "lstm", "persistence")
    return c
