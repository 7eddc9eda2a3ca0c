"""The grasp's desired trajectory from a grasp config (``reference`` block, paper §V-D).

Two kinds, chosen by ``config.reference.kind``:

* ``free_space_schedule``: the configured PWM schedule (:func:`schedule`) played once on the
  plate *without an object*; the noise-free tip path it produces is the target;
* ``blend``: a smooth step from the rest pose raising each tip's ``z`` by ``goal_dz_mm``.

This lives in the control layer because the controller factory needs it
(:func:`koopjax.control.factory.make_controller`) as much as the grasp experiment does; the
plant is passed in (anything with ``reset``, ``step``, ``true_tips_mm`` and ``safe_stop``),
so nothing here imports the evaluation layer.

Not jittable: :func:`build_reference` steps a plant.
"""

from __future__ import annotations

import numpy as np

from koopjax.control.factory import reference_block
from koopjax.control.references import blend_reference, duty_schedule
from koopjax.errors import ConfigError
from koopjax.plants.interface import INPUT_NAMES


def schedule(config, method: str | None = None, plate: str | None = None) -> np.ndarray:
    """The desired PWM schedule ``(steps, 2)`` (duty fractions) of ``method``'s reference block on ``plate``.

    ``method=None`` (the open-loop baseline, the paper's rows): ``config.reference``; the
    adaptive method's may be overridden, and any block's ``plates`` entry for ``plate``
    (:func:`koopjax.control.factory.reference_block`).
    """
    return _block_schedule(reference_block(config, method, plate), config)


def _block_schedule(r, config) -> np.ndarray:
    """:func:`schedule` of an already resolved reference block ``r``."""
    duties = np.asarray(r.schedule_duties, float)
    if duties.ndim == 1:
        duties = np.repeat(duties[:, None], len(INPUT_NAMES), axis=1)
    if len(r.schedule_times_s) != duties.shape[0]:
        raise ConfigError("grasp config: reference.schedule_times_s and reference.schedule_duties "
                          f"need the same number of waypoints; got {len(r.schedule_times_s)} and {duties.shape[0]}")
    lo, hi = config.mpc.u_min, config.mpc.u_max
    if np.any(duties < lo) or np.any(duties > hi):
        raise ConfigError(f"grasp config: reference.schedule_duties must lie in [{lo}, {hi}]; got {duties.tolist()}")
    return np.asarray(duty_schedule(r.schedule_times_s, duties, config.sim.sample_time_s, int(config.steps)))


def build_reference(sim, plate: str, config, method: str | None = None) -> np.ndarray:
    """The desired tip trajectory ``(steps + 1, 9)`` of ``method`` for ``plate`` (mm, plate frame).

    ``method`` selects the reference block (:func:`koopjax.control.factory.reference_block`;
    ``None``: ``config.reference``, shared by the paper's rows and the baselines), ``plate``
    its ``plates`` entry.

    ``free_space_schedule``: the noise-free tips while the schedule plays with no object.
    ``blend``: a smooth step from the rest pose, raising each tip's ``z`` by ``goal_dz_mm``.

    Not jittable: runs the simulator.
    """
    r = reference_block(config, method, plate)
    sim.reset(object_id=None, plate=plate, seed=int(config.seed))
    rest = sim.true_tips_mm()
    steps = int(config.steps)
    if r.kind == "free_space_schedule":
        rows = [rest]
        for duty in _block_schedule(r, config):
            sim.step(duty)
            rows.append(sim.true_tips_mm())
        sim.safe_stop()
        return np.array(rows)
    if r.kind == "blend":
        goal = rest.copy()
        goal[[2, 5, 8]] += np.asarray(r.goal_dz_mm, float)
        ramp = max(1, int(round(r.ramp_s / config.sim.sample_time_s)))
        return np.asarray(blend_reference(rest, goal, ramp, steps + 1))
    raise ConfigError(f"grasp config: reference.kind must be 'free_space_schedule' or 'blend'; got {r.kind!r}")
