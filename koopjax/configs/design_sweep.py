"""Design sweep: dictionaries × N_T × regularisation for ACD-EDMD (and EDMDc), online mode,
with model selection on training trials reported on held-out trials.

Grid: gripper dictionary with Hermite order 1–2, tip coordinate x/y/z, with and without cross
terms; Hermite-polynomial (degree 2) and thin-plate RBF (10 centres, 2 seeds) dictionaries;
ridge 0 (exact pseudo-inverse), 1e-4, 1e-2; prior toward zero or toward the previous window;
N_T from 2 to 20, every N_T scored on the same steps (t >= 20, ``common_rows``) so that
window lengths compare fairly. Designs of equal shape run in one vmapped call.

Run: ``koopjax evaluate --config design_sweep --data runs/online/raw --out runs/sweep``.
"""

from koopjax.evaluation.runner import base_config


def get_config():
    c = base_config()
    c.name = "design_sweep"
    c.mode = "online"
    c.n_t = tuple(range(2, 21))
    c.methods = ("acd_edmd", "edmdc", "persistence")
    c.acd_edmd.dictionary = ("gripper", "polynomial", "rbf")
    c.acd_edmd.order = (1, 2)
    c.acd_edmd.coordinate = ("x", "y", "z")
    c.acd_edmd.cross_terms = (True, False)
    c.acd_edmd.degree = (2,)
    c.acd_edmd.n_centers = (10,)
    c.acd_edmd.seed = (0, 1)
    c.acd_edmd.ridge = (0.0, 1e-4, 1e-2)
    c.acd_edmd.prior = ("none", "previous")
    c.edmdc.dictionary = ("identity", "polynomial")
    # Adaptive grids, used when named in --config.methods (their prior needs --train DIR).
    c.acd_edmd_prior.ridge = (0.1, 0.5, 2.0)
    c.acd_edmd_gated.threshold = (0.01, 0.3)
    c.acd_edmd_gated.ridge = (0.0, 0.3)
    c.acd_edmd_kalman.process_noise = (0.01, 0.1)
    c.common_rows = True           # every N_T scored on the same steps, so N_T values compare fairly
    c.selection.enabled = True
    c.selection.held_out = 0.25
    return c
