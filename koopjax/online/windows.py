"""Fixed-capacity masked windows cut from a whole trajectory.

A trajectory ``X (T+1, n)``, ``U (T, m)`` has ``T`` pairs ``(x_j, u_j) -> (x_{j+1}, u_{j+1})``.
At step ``t`` (predicting ``x_{t+1}``) the window holds the ``N_T`` most recent pairs
``j = t - N_T .. t - 1``, the last of which ends in the current state ``x_t``. The buffer has a
static ``capacity >= N_T``; older slots get weight 0, so ``N_T`` can be a traced value and one
compiled function (or one ``vmap``) serves every ``N_T`` up to the capacity.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from koopjax.estimators.base import Window


class PairArrays(NamedTuple):
    """All pairs of a trajectory, front-padded with ``capacity`` invalid pairs.

    Attributes:
      X, U, X_next, U_next: ``(capacity + T, ·)`` pair data, zeros where invalid.
      valid: ``(capacity + T,)`` bool, pair finite and not padding.
    """

    X: jax.Array
    U: jax.Array
    X_next: jax.Array
    U_next: jax.Array
    valid: jax.Array


def pair_arrays(X, U, capacity: int) -> PairArrays:
    """Splits a trajectory into padded pair arrays (pure; ``capacity`` static).

    A pair is valid when ``x_j``, ``u_j`` and ``x_{j+1}`` are finite (NaN marks an occluded
    marker). ``u_{j+1}`` (used only for a square ``K``) falls back to ``u_j`` at the end or
    when missing.
    """
    X, U = jnp.asarray(X), jnp.asarray(U)
    T = U.shape[0]
    U = U.astype(X.dtype)
    U_next = jnp.concatenate([U[1:], U[-1:]], axis=0)
    U_next = jnp.where(jnp.isfinite(U_next), U_next, U)
    Xc, Xn = X[:-1], X[1:]
    valid = (jnp.all(jnp.isfinite(Xc), -1) & jnp.all(jnp.isfinite(U), -1)
             & jnp.all(jnp.isfinite(Xn), -1))
    U_next = jnp.where(jnp.isfinite(U_next), U_next, 0.0)

    def pad(a):
        a = jnp.where(valid.reshape((T,) + (1,) * (a.ndim - 1)), a, 0.0)
        return jnp.concatenate([jnp.zeros((capacity,) + a.shape[1:], a.dtype), a], axis=0)

    valid_p = jnp.concatenate([jnp.zeros((capacity,), bool), valid])
    return PairArrays(pad(Xc), pad(U), pad(Xn), pad(U_next), valid_p)


def sliding_window(pairs: PairArrays, t, n_t, capacity: int) -> Window:
    """The window used at step ``t``: pairs ``t - n_t .. t - 1`` (weights 0 elsewhere).

    Args:
      pairs: from :func:`pair_arrays` with the same ``capacity``.
      t: step index (traced ok), ``0 <= t <= T``.
      n_t: window length ``N_T`` (traced ok), ``1 <= n_t <= capacity``.
      capacity: static buffer size.

    Returns:
      A :class:`Window` of ``capacity`` slots; slot ``capacity - 1`` is pair ``t - 1``.
    """
    take = lambda a: jax.lax.dynamic_slice_in_dim(a, t, capacity, axis=0)
    slot = jnp.arange(capacity)
    recent = slot >= capacity - n_t
    valid = take(pairs.valid) & recent
    w = valid.astype(pairs.X.dtype)
    return Window(take(pairs.X), take(pairs.U), take(pairs.X_next), take(pairs.U_next), w)
