"""The controller-step interface shared by the MPC and every run-loop shell.

A controller is a pure, jittable pair, compiled once before any actuator is enabled::

    state = controller.init(key)
    state, u, info = controller.step(state, x_obs)   # x_obs (n,), NaN if occluded

``u`` is always finite and inside the input box; ``info`` is a NamedTuple of scalars/arrays
(flags such as ``held_input`` or ``nonfinite_model``) that the shell logs.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax

Array = jax.Array


class Controller(NamedTuple):
    """A controller as two pure functions.

    Attributes:
      init: ``init(key) -> state``; ``key`` is a ``jax.random`` key (explicit RNG).
      step: ``step(state, x_obs) -> (state, u, info)`` with ``x_obs (n,)`` the latest
        observation (NaN entries for occluded markers) and ``u (m,)`` the input to apply now.
    """

    init: Callable[[Array], Any]
    step: Callable[[Any, Array], tuple[Any, Array, Any]]
