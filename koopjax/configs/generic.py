"""The generic evaluation: any dataset, its own states and inputs, no gripper assumptions.

What ``koopjax evaluate --data DIR [--train DIR]`` runs when no ``--config`` is given (see
:mod:`koopjax.evaluation.generic`, which fills in what depends on the dataset):

* ACD-EDMD with the ``acd`` dictionary over every state of the dataset (one sub-space per
  state: Hermite ``He_0 .. He_order``, or ``[1, sin θ] ⊗ [1, cos θ]`` for a state the dataset
  marks periodic in ``dataset.json`` metadata ``periodic_states``) and ``[1, u_j]`` for each
  input; EDMDc on a degree-2 polynomial dictionary; SINDy; the LSTM; persistence;
* online at ``N_T`` = 5, 10, 20 and offline, fitted on ``--train`` or, without it, on a
  split of the data by trial (a single-trial dataset is split in time);
* normalisation boxes from the data (states and inputs: their range plus 10 %).

Every key can be overridden as usual, e.g. ``--config.acd_edmd.order=2 --config.n_t=3,5``.
Copy this file to start a config of your own for a new system: ``koopjax evaluate`` treats
any config whose ``input_bounds`` is empty as generic (boxes, ``spaces`` and the split are
filled from the dataset).
"""

from koopjax.evaluation.runner import base_config


def get_config():
    c = base_config()
    c.name = "generic"
    c.mode = "both"
    c.n_t = (5, 10, 20)
    c.methods = ("acd_edmd", "edmdc", "sindy", "lstm", "persistence")
    # --- adaptive online estimators -----------------------------------------------------------
    # ADAPTIVE METHODS GO HERE: once koopjax.evaluation.designs lists "acd_edmd_prior",
    # "acd_edmd_gated" and "acd_edmd_kalman", append them to c.methods above and give each a
    # grid over the same dictionary, e.g. c.acd_edmd_prior = ml_collections.ConfigDict(
    # dict(dictionary=("acd",), order=c.acd_edmd.order, ...)); generic.prepare_generic fills
    # their "spaces" from the dataset like acd_edmd's.
    c.acd_edmd.dictionary = ("acd",)
    c.acd_edmd.order = (1,)
    c.acd_edmd.spaces = ("",)         # filled from the dataset's periodic_states
    c.edmdc.dictionary = ("polynomial",)
    c.edmdc.degree = (2,)
    c.input_bounds = ()               # empty: the data's range plus 10 % (filled per dataset)
    c.state_bounds = ()
    return c
