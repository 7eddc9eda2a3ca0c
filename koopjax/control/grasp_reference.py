"""The grasp's desired trajectory from a grasp config (``reference`` block, paper §V-D).

Two kinds, chosen by ``config.reference.kind``:

* ``free_space_schedule``: the configured PWM schedule (:func:`schedule`) played once on the
  plate *without an object*; the noise-free tip path it produces is the target;
* ``blend``: a smooth step from the rest pose raising each tip's ``z`` by ``goal_dz_mm``.

On the rig the schedule's free-space path is measured rather than simulated: play it with no
object (``koopjax run --config.controller.name=schedule``), then :func:`logged_waypoints`
reads the tips' path from the log and :func:`waypoint_overrides` turns it into the
``reference.kind = "waypoints"`` settings.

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


def logged_waypoints(run_dir, trials=None):
    """The tips' path of logged trials as waypoints: ``(times_s (W,), tips_mm (W, 9))``.

    Sample ``k``'s time is ``t[k] - t[0]`` of the first trial; with several trials the tips are
    their mean at each sample (NaN-aware, over the shortest trial's samples); a sample with an
    occluded tip in every trial is left out (the waypoints interpolate over it).

    Args:
      run_dir: a ``koopjax run`` folder (a logged dataset).
      trials: trial names to use (default: every trial in it).

    Raises:
      DatasetFormatError: an unreadable dataset; ConfigError: no usable sample.
    """
    from koopjax.data.dataset import read_dataset

    ds = read_dataset(run_dir)
    chosen = [ds.trial(name) for name in trials] if trials is not None else list(ds.trials)
    if not chosen:
        raise ConfigError(f"{run_dir}: no trial to read the tips' path from")
    n = min(tr.num_samples for tr in chosen)
    t = chosen[0].t[:n] - chosen[0].t[0]
    stack = np.stack([tr.X[:n] for tr in chosen])
    seen = np.all(np.any(np.isfinite(stack), axis=0), axis=1)
    if not np.any(seen):
        raise ConfigError(f"{run_dir}: every sample has an occluded tip; no waypoint to write")
    return t[seen], np.nanmean(stack[:, seen], axis=0)   # every coordinate of a kept sample seen at least once


def waypoint_overrides(times_s, tips_mm) -> list:
    """The command-line words that make ``(times_s, tips_mm)`` the MPC's desired trajectory.

    Args:
      times_s: ``(W,)`` increasing waypoint times, seconds.
      tips_mm: ``(W, 9)`` tip positions, mm, plate frame (:func:`logged_waypoints`).

    Returns:
      ``["--config.controller.reference.kind=waypoints", "...waypoint_times_s=(...)",
      "...waypoints_mm=((...),...)"]``, without spaces (safe for ``$(cat reference_waypoints.txt)``).
    """
    times = np.asarray(times_s, dtype=float).reshape(-1)
    tips = np.asarray(tips_mm, dtype=float)

    def tup(items):
        items = list(items)
        return "(" + ",".join(items) + ("," if len(items) == 1 else "") + ")"

    rows = tup(tup(f"{round(v, 1) + 0.0:.1f}" for v in row) for row in tips)   # + 0.0: no "-0.0"
    return ["--config.controller.reference.kind=waypoints",
            f"--config.controller.reference.waypoint_times_s={tup(f'{v:.3f}' for v in times)}",
            f"--config.controller.reference.waypoints_mm={rows}"]
