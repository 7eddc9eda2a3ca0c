"""Recursive least squares for EDMD: rank-one updates, downdates and forgetting.

The state holds ``P = R⁻¹`` with ``R = Σ_k β^{t-k} ψ_k ψ_kᵀ + β^t δ I`` and the readout
``W = P Σ_k β^{t-k} ψ_k y_kᵀ``. Each step costs ``O(N²)`` instead of a refit:

* update (add ``(ψ, y)``, forgetting ``β``): ``P ← (P - Pψψᵀ P / (β + ψᵀPψ)) / β``,
  ``W ← W + P ψ (yᵀ - ψᵀ W)``;
* downdate (remove the oldest pair of a sliding window): ``P ← P + Pψψᵀ P / (1 - ψᵀPψ)``,
  ``W ← W - P ψ (yᵀ - ψᵀ W)``.

With ``β = 1`` and a window of ``N_T`` pairs this equals the batch ridge fit
``weighted_lstsq(..., ridge=δ / N_T)`` (tests check it). Downdates lose accuracy in float32
over long runs; use float64 or the batch refit when that matters.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class RLSState(NamedTuple):
    """Attributes: P ``(N, N)`` inverse information matrix; W ``(N, k)`` readout."""

    P: jax.Array
    W: jax.Array


def rls_init(feature_dim: int, target_dim: int, delta: float = 1e-6, dtype=jnp.float64) -> RLSState:
    """``P = I / δ``, ``W = 0``: a ridge ``δ`` toward zero."""
    return RLSState(jnp.eye(feature_dim, dtype=dtype) / delta, jnp.zeros((feature_dim, target_dim), dtype))


def rls_update(state: RLSState, psi, y, forgetting: float = 1.0, weight=1.0) -> RLSState:
    """Adds the pair ``(ψ (N,), y (k,))``; ``weight = 0`` leaves the fit unchanged (masked pair)."""
    P, W = state
    psi = psi * jnp.sqrt(weight)
    y_eff = y * jnp.sqrt(weight)
    Pp = P @ psi
    P_new = (P - jnp.outer(Pp, Pp) / (forgetting + psi @ Pp)) / forgetting
    W_new = W + jnp.outer(P_new @ psi, y_eff - psi @ W)
    return RLSState(P_new, W_new)


def rls_downdate(state: RLSState, psi, y, weight=1.0) -> RLSState:
    """Removes a pair added earlier (sliding windows); ``weight`` must match its update."""
    P, W = state
    psi = psi * jnp.sqrt(weight)
    y_eff = y * jnp.sqrt(weight)
    Pp = P @ psi
    P_new = P + jnp.outer(Pp, Pp) / (1.0 - psi @ Pp)
    W_new = W - jnp.outer(P_new @ psi, y_eff - psi @ W)
    return RLSState(P_new, W_new)


def rls_predict(state: RLSState, psi):
    """``ψ W``: ``(N,)`` -> ``(k,)``."""
    return psi @ state.W


def recursive_online_predictions(dictionary, X, U, window: int | None = None, *,
                                 forgetting: float = 1.0, delta: float = 1e-6):
    """Online one-step predictions by RLS instead of a refit per step.

    Args:
      dictionary: an EDMD dictionary (inputs included).
      X: ``(T + 1, n)``; U: ``(T, m)``; NaN pairs are skipped.
      window: sliding window ``N_T`` (pairs older than ``N_T`` are downdated), or ``None``
        for a growing window with exponential ``forgetting``.
      forgetting: ``β`` in ``(0, 1]``.
      delta: initial ridge ``δ``.

    Returns:
      ``(T + 1, n)`` predictions aligned as :func:`koopjax.online.online_predictions`
      (NaN for ``t + 1 <= N_T``, or ``t + 1 <= 1`` without a window). Pure (``lax.scan``).
    """
    from koopjax.online.windows import pair_arrays

    X = jnp.asarray(X)
    U = jnp.asarray(U, X.dtype)
    T = U.shape[0]
    cap = 1 if window is None else int(window)
    pairs = pair_arrays(X, U, cap)  # pair j lives at index j + cap
    lift = lambda x, u: dictionary.lift(x, u)
    start = rls_init(dictionary.dim, dictionary.state_dim, delta, X.dtype)

    def _step(state, t):
        j = t - 1 + cap  # newest pair t - 1
        psi = lift(pairs.X[j], pairs.U[j])
        y = dictionary.normalize_state(pairs.X_next[j])
        state = rls_update(state, psi, y, forgetting, pairs.valid[j].astype(X.dtype))
        if window is not None:
            k = j - cap  # pair t - 1 - N_T leaves the window
            w_old = jnp.where(k >= cap, pairs.valid[jnp.maximum(k, 0)], False).astype(X.dtype)
            k = jnp.maximum(k, 0)
            psi_o = lift(pairs.X[k], pairs.U[k])
            y_o = dictionary.normalize_state(pairs.X_next[k])
            state = jax.lax.cond(w_old > 0, lambda s: rls_downdate(s, psi_o, y_o), lambda s: s, state)
        x_t, u_t = X[t], U[t]
        ok = (t >= cap) & jnp.all(jnp.isfinite(x_t)) & jnp.all(jnp.isfinite(u_t))
        z = lift(jnp.where(jnp.isfinite(x_t), x_t, 0.0), jnp.where(jnp.isfinite(u_t), u_t, 0.0))
        x_hat = dictionary.denormalize_state(rls_predict(state, z))
        return state, jnp.where(ok, x_hat, jnp.nan)

    # t = 0 has no pair yet; the scan starts at t = 1 with pair 0.
    _, P = jax.lax.scan(_step, start, jnp.arange(1, T))
    nan_rows = jnp.full((2, X.shape[1]), jnp.nan, X.dtype)
    return jnp.concatenate([nan_rows, P], axis=0)
