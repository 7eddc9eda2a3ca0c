"""Plants: the impure side that turns input duties into observed tip positions.

``interface`` defines the one protocol every plant implements (the MuJoCo simulator, the
emulated rig and the real rig), so the controller and the loggers never know which one runs.
"""

from koopjax.plants.interface import GraspOutcome, Observation, Plant

__all__ = ["GraspOutcome", "Observation", "Plant"]
