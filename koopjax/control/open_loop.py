"""An open-loop controller: a fixed duty schedule played one row per step.

What ``koopjax run --config.controller.name=schedule`` runs to measure the rig's desired
trajectory (the free-space tip path of the grasp's PWM schedule, see
:func:`koopjax.control.grasp_reference.logged_waypoints`), on the same run loop as the MPC.
"""

from __future__ import annotations

import jax.numpy as jnp

from koopjax.control.interface import Controller


def schedule_controller(duties):
    """A controller that plays ``duties`` open loop, one row per step, holding the last row after them.

    Args:
      duties: ``(T, m)`` duty fractions (e.g. :func:`koopjax.control.grasp_reference.schedule`).

    Returns:
      A pure :class:`koopjax.control.interface.Controller`; its state counts steps.
    """
    u = jnp.asarray(duties)
    last = u.shape[0] - 1

    def step(state, x_obs):
        return state + 1, u[jnp.minimum(state, last)].astype(x_obs.dtype), ()

    return Controller(init=lambda key: jnp.zeros((), jnp.int32), step=step)
