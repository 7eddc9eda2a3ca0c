"""koopjax: online Koopman-operator modelling and MPC of soft multi-fingered grippers in JAX.

The pipeline, one package per stage::

    dictionaries -> estimators (EDMD, EDMDc) & models (SINDy, LSTM) -> online -> control
                 -> plants (simulator) & hardware (rig shell) -> evaluation -> cli
"""

from koopjax.dictionaries import (Dictionary, acd_dictionary, gripper_dictionary,
                                  identity_dictionary, polynomial_dictionary, rbf_dictionary)
from koopjax.errors import (ConfigError, DataError, DatasetFormatError, HardwareError,
                            KoopjaxError, SafetyError, ShapeError)
from koopjax.estimators.base import Estimator, Window, make_window
from koopjax.estimators.edmd import (EDMDModel, edmd_estimator, eigenfunctions, fit_edmd,
                                     koopman_spectrum, predict, rollout)
from koopjax.estimators.edmdc import EDMDcModel, edmdc_estimator, fit_edmdc
from koopjax.estimators.adaptive import GaussianPrior, adaptive_estimator, fit_prior
from koopjax.online import online_predictions, recursive_online_predictions
from koopjax.models import lstm_estimator, persistence_estimator, sindy_estimator
from koopjax.control import make_controller, online_mpc_controller, run_closed_loop, shooting_mpc

__version__ = "0.1.0"

__all__ = [
    "ConfigError", "DataError", "DatasetFormatError", "Dictionary", "EDMDModel", "EDMDcModel",
    "Estimator", "GaussianPrior", "HardwareError", "KoopjaxError", "SafetyError", "ShapeError", "Window",
    "acd_dictionary", "adaptive_estimator", "edmd_estimator", "edmdc_estimator", "eigenfunctions", "fit_edmd",
    "fit_edmdc", "fit_prior", "gripper_dictionary", "identity_dictionary", "koopman_spectrum", "lstm_estimator",
    "make_controller", "make_window", "online_mpc_controller", "online_predictions",
    "persistence_estimator", "polynomial_dictionary", "predict", "rbf_dictionary",
    "recursive_online_predictions", "rollout", "run_closed_loop", "shooting_mpc", "sindy_estimator",
]
