"""koopjax: online Koopman-operator modelling and MPC of soft multi-fingered grippers in JAX.

The pipeline, one package per stage::

    dictionaries -> estimators (EDMD, EDMDc) & models (SINDy, LSTM) -> online -> control
                 -> plants (simulator) & hardware (rig shell) -> evaluation -> cli

The names below are imported on first use (PEP 562), so ``import koopjax`` and the
``koopjax`` command's start-up do not pay for JAX until a name that needs it is touched.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from koopjax.errors import (ConfigError, DataError, DatasetFormatError, HardwareError,
                            KoopjaxError, SafetyError, ShapeError)

__version__ = "0.1.0"

# public name -> the module that defines it
_LAZY = {
    **dict.fromkeys(("Dictionary", "acd_dictionary", "gripper_dictionary", "identity_dictionary",
                     "polynomial_dictionary", "rbf_dictionary"), "koopjax.dictionaries"),
    **dict.fromkeys(("Estimator", "Window", "make_window"), "koopjax.estimators.base"),
    **dict.fromkeys(("EDMDModel", "edmd_estimator", "eigenfunctions", "fit_edmd", "koopman_spectrum",
                     "predict", "rollout"), "koopjax.estimators.edmd"),
    **dict.fromkeys(("EDMDcModel", "edmdc_estimator", "fit_edmdc"), "koopjax.estimators.edmdc"),
    **dict.fromkeys(("GaussianPrior", "adaptive_estimator", "fit_prior"), "koopjax.estimators.adaptive"),
    **dict.fromkeys(("online_predictions", "recursive_online_predictions"), "koopjax.online"),
    **dict.fromkeys(("lstm_estimator", "persistence_estimator", "sindy_estimator"), "koopjax.models"),
    **dict.fromkeys(("make_controller", "online_mpc_controller", "run_closed_loop", "shooting_mpc"),
                    "koopjax.control"),
}

__all__ = sorted(["ConfigError", "DataError", "DatasetFormatError", "HardwareError", "KoopjaxError",
                  "SafetyError", "ShapeError", *_LAZY])


# sub-packages reachable as attributes (``koopjax.estimators.edmd``), imported on first use
_SUBPACKAGES = ("cli", "configs", "control", "data", "dictionaries", "estimators", "evaluation", "hardware",
                "models", "online", "plants")


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        if name in _SUBPACKAGES:
            return importlib.import_module(f"koopjax.{name}")   # the import sets the attribute
        raise AttributeError(f"module 'koopjax' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value      # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:   # the same names for static tools
    from koopjax.control import make_controller, online_mpc_controller, run_closed_loop, shooting_mpc
    from koopjax.dictionaries import (Dictionary, acd_dictionary, gripper_dictionary, identity_dictionary,
                                      polynomial_dictionary, rbf_dictionary)
    from koopjax.estimators.adaptive import GaussianPrior, adaptive_estimator, fit_prior
    from koopjax.estimators.base import Estimator, Window, make_window
    from koopjax.estimators.edmd import (EDMDModel, edmd_estimator, eigenfunctions, fit_edmd, koopman_spectrum,
                                         predict, rollout)
    from koopjax.estimators.edmdc import EDMDcModel, edmdc_estimator, fit_edmdc
    from koopjax.models import lstm_estimator, persistence_estimator, sindy_estimator
    from koopjax.online import online_predictions, recursive_online_predictions
