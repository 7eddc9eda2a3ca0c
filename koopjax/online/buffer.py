"""A ring buffer of snapshot pairs for closed-loop use (the controller's window).

Unlike :mod:`koopjax.online.windows`, which cuts windows from a known trajectory, the
buffer is filled one pair at a time as observations arrive. Its state is a NamedTuple of
fixed shapes, so pushing and windowing never recompile inside a control loop.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from koopjax.estimators.base import Window


class PairBuffer(NamedTuple):
    """The last ``capacity`` pairs, oldest first.

    Attributes:
      X: ``(capacity, n)``; U: ``(capacity, m)``; X_next: ``(capacity, n)``;
      U_next: ``(capacity, m)`` (the input applied at ``X_next``, filled by the next push).
      valid: ``(capacity,)`` bool; False for empty slots and pairs with a non-finite entry.
    """

    X: jax.Array
    U: jax.Array
    X_next: jax.Array
    U_next: jax.Array
    valid: jax.Array


def buffer_init(capacity: int, state_dim: int, input_dim: int, dtype=jnp.float32) -> PairBuffer:
    """An empty buffer (all slots invalid)."""
    z = lambda k: jnp.zeros((capacity, k), dtype)
    return PairBuffer(z(state_dim), z(input_dim), z(state_dim), z(input_dim),
                      jnp.zeros((capacity,), bool))


def buffer_push(buf: PairBuffer, x, u, x_next) -> PairBuffer:
    """Appends the pair ``(x, u) -> x_next``, dropping the oldest. Pure and jittable.

    A pair with any non-finite entry is stored as invalid (zeros) so it never poisons a fit.
    The newest previous pair gets ``U_next = u``.
    """
    dtype = buf.X.dtype
    x, u, x_next = (jnp.asarray(a, dtype) for a in (x, u, x_next))
    ok = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(u)) & jnp.all(jnp.isfinite(x_next))
    clean = lambda a: jnp.where(ok, a, 0.0)
    roll = lambda a, new: jnp.concatenate([a[1:], new[None]], axis=0)
    u_safe = jnp.where(jnp.isfinite(u), u, 0.0)
    U_next = buf.U_next.at[-1].set(jnp.where(buf.valid[-1], u_safe, buf.U_next[-1]))
    return PairBuffer(roll(buf.X, clean(x)), roll(buf.U, clean(u)), roll(buf.X_next, clean(x_next)),
                      roll(U_next, clean(u)), roll(buf.valid, ok))


def buffer_window(buf: PairBuffer, n_t) -> Window:
    """The window of the last ``n_t`` slots (``n_t`` may be traced)."""
    capacity = buf.X.shape[0]
    recent = jnp.arange(capacity) >= capacity - n_t
    w = (buf.valid & recent).astype(buf.X.dtype)
    return Window(buf.X, buf.U, buf.X_next, buf.U_next, w)
