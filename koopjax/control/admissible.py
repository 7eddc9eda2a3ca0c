"""Physical admissibility of a refit model: checks a controller applies before trusting a fit.

A window of ``N_T`` pairs taken while the fingers press on an object can "show" that more
pressure lowers a fingertip: the object pushes back while the duty rises. A model fitted on
such a window has an input gain of the wrong sign, and an MPC that trusts it lowers the duty
of a board whose finger should press harder, so the object slips. The actuator physics rules
that out: in pressurise mode a board's duty raises the stall pressure of the chambers it
feeds, and a higher pressure never bends a finger less. :func:`input_gain_check` turns such
known signs into a test on a refit model, which the controller uses to keep the last
admissible model instead (``online_mpc_controller(admissible=...)``).

Pure and jittable.
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.errors import ConfigError


def input_gain_check(predict: Callable, signs: Sequence[tuple[int, int, int]], input_dim: int,
                     tolerance: float = 0.0, steps: int = 1) -> Callable:
    """``check(params, x, u) -> bool``: every listed input gain has its known sign, 1 to ``steps`` steps ahead.

    The gain ``k`` steps ahead is that of the model's own ``k``-step prediction with ``u``
    held (``x̂_{t+k}`` re-lifted at every step, as the MPC rolls it out), so a model whose
    one-step gain is right but whose dynamics turn it around over the MPC's horizon fails too.

    Args:
      predict: ``predict(params, x, u) -> (n,)`` the estimator's one-step prediction.
      signs: ``(state i, input j, sign ±1)`` triples: ``sign · ∂x̂_{t+1,i}/∂u_j >= -tolerance``
        is required at the point checked.
      input_dim: ``m``.
      tolerance: slack in state units per unit of input (0: the sign itself).
      steps: how many steps ahead the gains are checked (the MPC horizon; at least 1).

    Returns:
      A pure function of ``(params, x (n,), u (m,))`` returning a ``()`` bool. For the
      gripper dictionary the prediction is affine in each input, so the gain does not depend
      on ``u``; it is checked at the given ``u`` anyway (other dictionaries).

    Raises:
      ConfigError: an empty list, a sign not ±1 or an input index out of range.
    """
    signs = [(int(i), int(j), int(s)) for i, j, s in signs]
    if int(steps) < 1:
        raise ConfigError(f"input_gain_check: steps must be >= 1; got {steps}")
    if not signs:
        raise ConfigError("input_gain_check: give at least one (state, input, sign) triple")
    for i, j, s in signs:
        if s not in (-1, 1) or not 0 <= j < input_dim or i < 0:
            raise ConfigError(f"input_gain_check: bad triple (state {i}, input {j}, sign {s}); "
                              f"sign must be ±1 and the input in 0..{input_dim - 1}")
    rows = np.array([i for i, _, _ in signs])
    cols = np.array([j for _, j, _ in signs])
    sign = np.array([s for _, _, s in signs], float)

    def ahead(params, x, v):
        def one(x_k, _):
            x_next = predict(params, x_k, v)
            return x_next, x_next

        return jax.lax.scan(one, x, None, length=int(steps))[1]  # (steps, n)

    def check(params, x, u):
        J = jax.jacfwd(lambda v: ahead(params, x, v))(u)  # (steps, n, m)
        gains = J[:, rows, cols] * jnp.asarray(sign, J.dtype)
        return jnp.all(gains >= -tolerance)

    return check


def finger_gain_signs(input_fingers: Sequence[Sequence[int]], coordinate: int = 2, axes: int = 3) -> list:
    """``(state, input, +1)`` for each finger's ``coordinate`` (z: 2) and the board driving it (1-based fingers)."""
    return [(axes * (int(f) - 1) + coordinate, j, 1) for j, fingers in enumerate(input_fingers) for f in fingers]
