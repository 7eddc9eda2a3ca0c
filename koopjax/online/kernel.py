"""The sliding-window kernel route: every step's EDMD refit of a trajectory at once.

For ridge ``λ > 0`` the window fit has the dual form (see :mod:`koopjax.estimators.linalg`)
``W = W_0 + Ψ_wᵀ α`` with ``(Ψ_w Ψ_wᵀ + M_w λ I) α = Y_w - Ψ_w W_0``, and the prediction at
step ``t`` needs only inner products ``Ψ(x_t, u_t) · Ψ(x_j, u_j)`` with the window's samples.
Consecutive windows share all but one sample, so all inner products a trajectory needs sit
in a band ``G_k[t] = Ψ_t · Ψ_{t-k}``, ``k = 0 .. capacity``, computed once (``O(T · C · N)``
instead of ``O(T · C² · N)``). The prediction ``k_tᵀ S⁻¹ R`` needs one solve with the single
right-hand side ``k_t`` (``S`` is symmetric), not ``n``. Each window then costs one ``C × C``
Cholesky factorisation, written
out entry by entry so that every operation is an element-wise operation over *all windows*
(the time axis is the vector axis) — no per-window LAPACK call, no tiny matrix products.

The result equals :func:`koopjax.estimators.linalg.weighted_lstsq` with the same ridge and
prior for every window (a test checks it); it is a Tikhonov fit, not the ``λ = 0``
pseudo-inverse, and it cannot carry a prior toward the *previous* window (no sequential
state). Use ``online_predictions(..., method="scan")`` for those.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from koopjax.dictionaries.base import Dictionary


def _shift(a, s: int):
    """``out[t] = a[t - s]`` along axis 0, zeros where ``t < s`` (static ``s >= 0``)."""
    if s == 0:
        return a
    pad = jnp.zeros((s,) + a.shape[1:], a.dtype)
    return jnp.concatenate([pad, a[: a.shape[0] - s]], axis=0)


def _cholesky_solve(S, r):
    """Solves ``S β = r`` for all windows at once; ``S[a][b]`` and ``r[a]`` are ``(T,)`` arrays."""
    C = len(S)
    L = [[None] * C for _ in range(C)]
    inv_diag = [None] * C
    for j in range(C):
        d = S[j][j]
        for k in range(j):
            d = d - L[j][k] * L[j][k]
        inv_diag[j] = jax.lax.rsqrt(d)
        for i in range(j + 1, C):
            s = S[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv_diag[j]
    z = [None] * C
    for i in range(C):
        s = r[i]
        for k in range(i):
            s = s - L[i][k] * z[k]
        z[i] = s * inv_diag[i]
    x = [None] * C
    for i in reversed(range(C)):
        s = z[i]
        for k in range(i + 1, C):
            s = s - L[k][i] * x[k]
        x[i] = s * inv_diag[i]
    return x


def kernel_online_predictions(dictionary: Dictionary, X, U, n_t, *, capacity: int, ridge: float,
                              prior_readout=None):
    """One-step online predictions for every step of a trajectory (pure; jit/vmap it).

    Args:
      dictionary: an EDMD dictionary with inputs.
      X: ``(T + 1, n)`` states (NaN allowed); U: ``(T, m)`` inputs.
      n_t: ``()`` window length, ``1 <= n_t <= capacity`` (traced ok).
      capacity: static window capacity ``C``.
      ridge: Tikhonov weight ``λ > 0`` (as in ``weighted_lstsq``).
      prior_readout: optional fixed ``(N, n)`` readout to regularise toward.

    Returns:
      ``(T + 1, n)`` predictions aligned as :func:`koopjax.online.online_predictions`.
    """
    X = jnp.asarray(X)
    U = jnp.asarray(U, X.dtype)
    T, C = U.shape[0], capacity
    cur_ok = jnp.all(jnp.isfinite(X[:-1]), -1) & jnp.all(jnp.isfinite(U), -1)
    pair_ok = cur_ok & jnp.all(jnp.isfinite(X[1:]), -1)
    Xc = jnp.where(cur_ok[:, None], X[:-1], 0.0)
    Uc = jnp.where(cur_ok[:, None], U, 0.0)
    Psi = jax.vmap(dictionary.lift)(Xc, Uc)                       # (T, N), row t = Ψ(x_t, u_t)
    Y = dictionary.normalize_state(jnp.where(pair_ok[:, None], X[1:], 0.0))
    if prior_readout is not None:
        Y = Y - Psi @ prior_readout
    v = pair_ok.astype(X.dtype)
    Psi_pairs = Psi * v[:, None]
    # band[k][t] = Ψ_t · Ψ_{t-k} over valid pairs (the current row t is never masked).
    band = [jnp.sum(Psi * _shift(Psi_pairs, k), axis=-1) for k in range(C + 1)]
    steps = jnp.arange(T)
    # slot a of the window at step t holds pair j = t - C + a.
    w = [(_shift(v, C - a) * ((a >= C - n_t) & (steps - C + a >= 0))).astype(X.dtype) for a in range(C)]
    m_w = sum(w)
    S = [[None] * C for _ in range(C)]
    for a in range(C):
        for b in range(a + 1):
            g = _shift(band[a - b], C - a)  # Ψ_{j_a} · Ψ_{j_b}, j_a >= j_b
            S[a][b] = w[a] * w[b] * g
            S[b][a] = S[a][b]
        S[a][a] = S[a][a] + m_w * ridge + (1.0 - w[a])
    # pred_t = k_tᵀ S⁻¹ R with k_t[a] = w_a Ψ_t · Ψ_{j_a}; S is symmetric, so solve S β = k_t
    # (one right-hand side) and contract β with R instead of solving for all n columns of R.
    k = [w[a] * band[C - a] for a in range(C)]
    beta = _cholesky_solve(S, k)
    pred = sum((beta[a] * w[a])[:, None] * _shift(Y, C - a) for a in range(C))
    if prior_readout is not None:
        pred = pred + Psi @ prior_readout
    pred = dictionary.denormalize_state(pred)
    ok = (steps >= n_t) & (m_w > 0) & cur_ok
    P = jnp.where(ok[:, None], pred, jnp.nan)
    return jnp.concatenate([jnp.full((1, X.shape[1]), jnp.nan, P.dtype), P], axis=0)
