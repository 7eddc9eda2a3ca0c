"""Plain-NumPy float64 reference implementations (test oracles and benchmark baselines).

Written independently of the JAX code paths — the paper's formulas transcribed directly —
so that agreement between the two means something.
"""

from __future__ import annotations

import numpy as np


def gripper_lift(x, u, coordinate_index: int = 2):
    """The paper's 29-term dictionary for 3 fingers and 2 inputs, written out by hand."""
    c1, c2, c3 = x[coordinate_index], x[3 + coordinate_index], x[6 + coordinate_index]
    d_xi = np.array([1.0, c1, c2, c3, c1 * c2, c1 * c3, c2 * c3, c1 * c2 * c3])
    return np.concatenate([x, d_xi[4:], u[0] * d_xi, u[1] * d_xi])


def edmd_pinv(Psi, Y, rcond=1e-12):
    """``pinv(G) @ A`` with ``G = ΨᵀΨ / M``, ``A = ΨᵀY / M`` (paper eq. 2)."""
    M = Psi.shape[0]
    G = Psi.T @ Psi / M
    A = Psi.T @ Y / M
    return np.linalg.pinv(G, rcond=rcond, hermitian=True) @ A


def online_predictions_numpy(lift, X, U, n_t, rcond=1e-12, shift=None, scale=None):
    """Per-window loop: refit ``pinv(G) A`` on the last ``n_t`` finite pairs at each step.

    Args:
      lift: ``lift(x_tilde, u_tilde) -> (N,)`` on normalised variables.
      X: ``(T + 1, n)``; U: ``(T, m)``.
      shift, scale: ``(n + m,)`` normalisation (defaults: identity).

    Returns:
      ``(T + 1, n)`` predictions with NaN where none exists, as ``online_predictions``.
    """
    X = np.asarray(X, np.float64)
    U = np.asarray(U, np.float64)
    T, n = U.shape[0], X.shape[1]
    shift = np.zeros(n + U.shape[1]) if shift is None else np.asarray(shift, np.float64)
    scale = np.ones(n + U.shape[1]) if scale is None else np.asarray(scale, np.float64)
    nx = lambda x: (x - shift[:n]) / scale[:n]
    nu = lambda u: (u - shift[n:]) / scale[n:]
    out = np.full((T + 1, n), np.nan)
    for t in range(n_t, T):
        rows = [j for j in range(t - n_t, t)
                if np.isfinite(X[j]).all() and np.isfinite(U[j]).all() and np.isfinite(X[j + 1]).all()]
        if not rows or not (np.isfinite(X[t]).all() and np.isfinite(U[t]).all()):
            continue
        Psi = np.stack([lift(nx(X[j]), nu(U[j])) for j in rows])
        Y = np.stack([nx(X[j + 1]) for j in rows])
        W = edmd_pinv(Psi, Y, rcond)
        out[t + 1] = lift(nx(X[t]), nu(U[t])) @ W * scale[:n] + shift[:n]
    return out
