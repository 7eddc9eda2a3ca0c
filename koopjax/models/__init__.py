"""Baseline models on the common window interface: SINDy, LSTM, persistence.

Each factory returns an :class:`koopjax.estimators.base.Estimator` (``init``, ``fit``,
``predict``), so the online loop, the evaluation sweeps and the MPC use them exactly as they
use ACD-EDMD.
"""

from koopjax.models.library import (LibrarySpec, library_size, sindy_feature_names,
                                    sindy_library)
from koopjax.models.lstm import LstmParams, lstm_estimator
from koopjax.models.persistence import PersistenceParams, persistence_estimator
from koopjax.models.sindy import (SindyParams, fit_sindy, lasso_admm, lasso_fista, lasso_objective,
                                  sindy_estimator, soft_threshold)

__all__ = [
    "LibrarySpec", "library_size", "sindy_feature_names", "sindy_library",
    "LstmParams", "lstm_estimator",
    "PersistenceParams", "persistence_estimator",
    "SindyParams", "fit_sindy", "lasso_admm", "lasso_fista", "lasso_objective", "sindy_estimator",
    "soft_threshold",
]
