"""The plant protocol shared by the simulator, the emulated rig and the real rig.

Not jittable: every method of a plant performs I/O or advances a physics engine.

Conventions (``DESIGN.md`` §3, §5):

* states are the fingertip positions ``[x1, y1, z1, x2, y2, z2, x3, y3, z3]`` in millimetres in
  the plate frame (origin at the plate centre, z along the plate normal), NaN where the
  marker is occluded;
* inputs are the two pump PWM duties ``[u1, u2]`` as fractions (0.20 = 20 %), board 1 driving
  fingers 1 and 3, board 2 driving finger 2;
* one :meth:`Plant.step` advances exactly one sample period (0.5 s on the rig).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

STATE_NAMES: tuple[str, ...] = tuple(f"{c}{i}" for i in (1, 2, 3) for c in ("x", "y", "z"))
INPUT_NAMES: tuple[str, ...] = ("u1", "u2")


class Observation(NamedTuple):
    """One sample as a plant reports it.

    Attributes:
      t: time since reset, seconds.
      tips: ``(3 * n_fingers,)`` tip positions in mm, plate frame; NaN where occluded.
      pressures: ``(n_boards,)`` chamber gauge pressures in kPa (NaN if not measured).
      duty: ``(n_inputs,)`` the duties actually applied during the last period (after
        clamping), fractions.
      info: free-form extra fields (arm phase, object height, ...), never used by the core.
    """

    t: float
    tips: np.ndarray
    pressures: np.ndarray
    duty: np.ndarray
    info: dict


class GraspOutcome(NamedTuple):
    """Result of a lift test (paper §V-D): held until fully lifted and for ``hold_s`` after.

    Attributes:
      success: the object stayed in the grasp for the whole lift and hold.
      lifted_mm: how far the object rose, millimetres.
      held_s: how long it stayed held after the lift finished, seconds.
      reason: a short human-readable explanation ("held", "slipped during lift", ...).
    """

    success: bool
    lifted_mm: float
    held_s: float
    reason: str


@runtime_checkable
class Plant(Protocol):
    """What the run loop, the controller shell and the loggers need from a plant."""

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    sample_time: float  # seconds

    def reset(self, *, object_id: int | None = None, plate: str = "symmetric",
              seed: int = 0) -> Observation:
        """Starts a trial: fingers at rest, arm at pre-grasp over ``object_id`` (None: no object)."""
        ...

    def step(self, duty: np.ndarray) -> Observation:
        """Applies ``duty`` (``(n_inputs,)`` fractions, clamped to the safe range) for one period."""
        ...

    def lift_test(self, duty: np.ndarray, hold_s: float = 3.0) -> GraspOutcome:
        """Lifts the arm while holding ``duty``, then holds for ``hold_s``; reports the outcome."""
        ...

    def safe_stop(self) -> None:
        """Pumps off and vent (idempotent, never raises on an already-stopped plant)."""
        ...

    def close(self) -> None:
        """Releases the plant's resources after :meth:`safe_stop`."""
        ...
