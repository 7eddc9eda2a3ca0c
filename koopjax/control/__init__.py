"""Control: shooting MPC and the online modelling-and-control loop of paper Alg. 1.

``shooting_mpc`` builds a projected-gradient MPC over any estimator's ``predict``;
``online_mpc_controller`` wraps it with the window update and refit of Alg. 1 into a pure
:class:`Controller`; ``references`` holds the desired-trajectory helpers; ``uncertainty`` the
optional cost on model uncertainty (the window fit's leverage).
"""

from koopjax.control.controller import (OnlineMPCState, StepInfo, online_mpc_controller, reference_window,
                                        run_closed_loop)
from koopjax.control.factory import controller_from_config, make_controller
from koopjax.control.interface import Controller
from koopjax.control.mpc import MPCSolution, ShootingMPC, default_optimizer, shift_plan, shooting_mpc
from koopjax.control.references import blend_reference, duty_schedule, tracking_weights, waypoint_reference
from koopjax.control.uncertainty import ModelUncertainty, leverage, leverage_uncertainty

__all__ = ["Controller", "MPCSolution", "controller_from_config", "make_controller", "OnlineMPCState", "ShootingMPC", "StepInfo", "blend_reference",
           "default_optimizer", "duty_schedule", "leverage", "leverage_uncertainty", "ModelUncertainty", "online_mpc_controller", "reference_window",
           "run_closed_loop", "shift_plan", "shooting_mpc", "tracking_weights", "waypoint_reference"]
