"""Plants: the impure side that turns input duties into observed tip positions.

``interface`` defines the one protocol every plant implements (the MuJoCo simulator, the
emulated rig and the real rig), so the controller and the loggers never know which one runs.

The simulator (``GripperSim``, ``run_trials``, ``TrialSpec``, ``run_protocol``) is loaded
lazily on first access, so importing the interface never imports MuJoCo.
"""

from koopjax.plants.interface import INPUT_NAMES, STATE_NAMES, GraspOutcome, Observation, Plant

_LAZY = {
    "GripperSim": "koopjax.plants.sim",
    "OcclusionProcess": "koopjax.plants.sim",
    "MODES": "koopjax.plants.sim",
    "TrialSpec": "koopjax.plants.batch",
    "TrialResult": "koopjax.plants.batch",
    "run_trial": "koopjax.plants.batch",
    "run_trials": "koopjax.plants.batch",
    "build_specs": "koopjax.plants.protocols",
    "make_duties": "koopjax.plants.protocols",
    "run_protocol": "koopjax.plants.protocols",
    "SimParams": "koopjax.plants.params",
    "OBJECTS": "koopjax.plants.params",
    "PLATES": "koopjax.plants.params",
    "constant_curvature_tips_mm": "koopjax.plants.mjcf",
    "rest_tips_mm": "koopjax.plants.kinematics",
    "steady_tips_mm": "koopjax.plants.kinematics",
    "tips_from_angles_mm": "koopjax.plants.kinematics",
    "tips_from_pressures_mm": "koopjax.plants.kinematics",
}

__all__ = ["GraspOutcome", "INPUT_NAMES", "Observation", "Plant", "STATE_NAMES", *sorted(_LAZY)]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'koopjax.plants' has no attribute {name!r}")
