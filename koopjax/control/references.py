"""Desired trajectories for the grasp: hand-designed, the same for every object (paper §V-D).

A desired trajectory is an array ``(T, n)`` sampled at the controller period; row ``k`` is the
target for the observation at step ``k``. Two ways to write one down, both pure:

* :func:`waypoint_reference` interpolates hand-picked waypoints ``(time_s, value)`` per
  coordinate (linear between waypoints, held after the last);
* :func:`blend_reference` moves from a start pose to a goal pose along a smooth-step
  profile, for targets given as two poses.

:func:`duty_schedule` interpolates a PWM schedule the same way: it is both the open-loop
baseline's input and, played on the plant without an object, the source of the grasp
reference (see :mod:`koopjax.control.grasp_reference`). Which coordinates count is decided by the
MPC's ``state_weights`` (:func:`tracking_weights`), not by the reference.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


def _interp_columns(times_s, values, t):
    times_s = jnp.asarray(times_s, dtype=jnp.result_type(float))
    values = jnp.asarray(values, dtype=times_s.dtype)
    if values.ndim == 1:
        values = values[:, None]
    return jax.vmap(lambda col: jnp.interp(t, times_s, col), in_axes=1, out_axes=1)(values)


def waypoint_reference(times_s: Sequence[float], values, sample_time: float, steps: int) -> Array:
    """Piecewise-linear trajectory through waypoints, sampled every ``sample_time``.

    Args:
      times_s: ``(W,)`` increasing waypoint times, seconds.
      values: ``(W, n)`` waypoint values (state units, e.g. mm), or ``(W,)`` for ``n = 1``.
      sample_time: controller period, seconds (0.5 on the rig).
      steps: number of samples ``T``.

    Returns:
      ``(T, n)``; before the first waypoint the first value, after the last the last value.
    """
    t = jnp.arange(steps) * sample_time
    return _interp_columns(times_s, values, t)


def duty_schedule(times_s: Sequence[float], duties, sample_time: float, steps: int) -> Array:
    """A PWM schedule ``(T, m)`` through waypoints (same rules as :func:`waypoint_reference`).

    Args:
      times_s: ``(W,)`` increasing times, seconds.
      duties: ``(W, m)`` duty fractions, or ``(W,)`` for one value driving every input.
      sample_time: period, seconds.
      steps: number of periods ``T``.

    Returns:
      ``(T, m)`` duty fractions; row ``k`` is applied during period ``k``.
    """
    return waypoint_reference(times_s, duties, sample_time, steps)


def blend_reference(start, goal, ramp_steps: int, steps: int, delay_steps: int = 0) -> Array:
    """Smooth-step move from ``start`` to ``goal``: ``s(k) = 3 a^2 - 2 a^3``, ``a = k / ramp``.

    Args:
      start: ``(n,)`` pose at step 0 (e.g. the tips at rest).
      goal: ``(n,)`` pose reached after the ramp (e.g. the closed grasp).
      ramp_steps: samples the move takes (>= 1).
      steps: number of samples ``T``.
      delay_steps: samples spent at ``start`` before the ramp begins.

    Returns:
      ``(T, n)``: ``start + s(k) (goal - start)``, zero velocity at both ends.
    """
    start, goal = jnp.asarray(start), jnp.asarray(goal)
    a = jnp.clip((jnp.arange(steps) - delay_steps) / max(int(ramp_steps), 1), 0.0, 1.0)
    s = a * a * (3.0 - 2.0 * a)
    return start[None] + s[:, None].astype(start.dtype) * (goal - start)[None]


def tracking_weights(state_dim: int, tracked: Sequence[int], weight: float | Sequence[float] = 1.0) -> np.ndarray:
    """State weights ``Q`` diagonal that track only the listed coordinates.

    Args:
      state_dim: ``n``.
      tracked: indices of the tracked coordinates (e.g. the ``z`` of every tip: 2, 5, 8).
      weight: weight per tracked coordinate (1/unit^2), scalar or one per index.

    Returns:
      ``(n,)`` float array, zero for untracked coordinates.
    """
    q = np.zeros(state_dim)
    q[list(tracked)] = np.broadcast_to(np.asarray(weight, float), (len(tracked),))
    return q
