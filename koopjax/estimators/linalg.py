"""Weighted, regularised minimum-norm least squares — the numerical heart of EDMD.

Every estimator here solves, for features ``Ψ (M, N)``, targets ``Y (M, k)``, pair weights
``w (M,)`` (0 masks a pair), ``M_w = Σ w``, a ridge ``λ >= 0`` and a prior ``W_0 (N, k)``::

    W = argmin  (1/M_w) Σ_m w_m ‖Ψ_m W - Y_m‖² + λ ‖W - W_0‖²_F          (minimum norm)

With ``λ = 0`` this is paper eq. 2, ``W = G† A`` with ``G = (1/M_w) Ψᵀ diag(w) Ψ`` and
``A = (1/M_w) Ψᵀ diag(w) Y``, the pseudo-inverse truncating eigenvalues of ``G`` below
``rcond · λ_max(G)`` — exactly ``numpy.linalg.pinv(G, rcond=rcond) @ A``.

Two exact routes (same answer; the choice is static, by shape):

* ``"primal"``: eigen-decomposition of the ``N × N`` Gram ``G``;
* ``"dual"``: the ``M × M`` kernel side, ``W = W_0 + Ψ_wᵀ (Ψ_w Ψ_wᵀ + M_w λ I)† (Y_w - Ψ_w W_0)``
  with ``Ψ_w = diag(√w) Ψ`` — far cheaper when ``M = N_T`` is smaller than ``N``. The
  non-zero eigenvalues of ``Ψ_w Ψ_wᵀ`` are ``M_w`` times those of ``G``, so the same
  relative tolerance truncates the same directions;
* ``"cholesky"``: the dual route by Cholesky factorisation, valid only for ``λ > 0``
  (always well posed), the fastest on CPU.

Rank-deficient windows (constant PWM, repeated samples) give the finite minimum-norm
answer; a window with no valid pair gives ``W_0``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

SOLVERS = ("auto", "primal", "dual", "cholesky")


class LstsqResult(NamedTuple):
    """Solution of the weighted least-squares problem.

    Attributes:
      W: ``(N, k)`` coefficients.
      rank: ``()`` int, eigenvalues kept by the pseudo-inverse of the (regularised) system,
        at most ``count``; with ``ridge = 0`` the numerical rank of the weighted data.
      count: ``()`` number of pairs with positive weight.
    """

    W: jax.Array
    rank: jax.Array
    count: jax.Array


def default_rcond(dtype, size: int) -> float:
    """Relative eigenvalue cut-off of the Gram matrix: ``10 · size · eps(dtype)``."""
    return 10.0 * size * float(jnp.finfo(dtype).eps)


def _pinv_psd(S, rcond):
    """Pseudo-inverse of a symmetric PSD matrix by ``eigh``, and the number of kept eigenvalues."""
    lam, V = jnp.linalg.eigh(S)
    tol = rcond * jnp.max(lam)
    keep = (lam > tol) & (lam > 0)
    inv = jnp.where(keep, 1.0 / jnp.where(keep, lam, 1.0), 0.0)
    return (V * inv[None, :]) @ V.T, jnp.sum(keep)


def weighted_lstsq(Psi, Y, weights, *, rcond=None, ridge=0.0, prior=None,
                   solver: str = "auto") -> LstsqResult:
    """Solves the problem in the module docstring.

    Args:
      Psi: ``(M, N)`` features; rows with weight 0 must be finite (zeros are fine).
      Y: ``(M, k)`` targets.
      weights: ``(M,)`` non-negative pair weights.
      rcond: relative eigenvalue tolerance of the pseudo-inverse (``None``: ``default_rcond``).
      ridge: Tikhonov weight ``λ`` (per mean-squared residual, as ``G + λ I``).
      prior: ``(N, k)`` model the ridge pulls toward (``None``: zeros).
      solver: ``"auto"`` (dual when ``M < N``), ``"primal"``, ``"dual"`` or ``"cholesky"``.

    Returns:
      :class:`LstsqResult`. Pure and jittable; ``solver`` is static.
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}; got {solver!r}")
    M, N = Psi.shape
    dtype = Psi.dtype
    if rcond is None:
        rcond = default_rcond(dtype, max(M, N))
    w = jnp.maximum(jnp.asarray(weights, dtype), 0.0)
    count = jnp.sum(w > 0)
    m_w = jnp.maximum(jnp.sum(w), jnp.finfo(dtype).tiny)
    W0 = jnp.zeros((N, Y.shape[1]), dtype) if prior is None else jnp.asarray(prior, dtype)
    sw = jnp.sqrt(w)[:, None]
    Pw = Psi * sw
    Rw = (Y - Psi @ W0) * sw
    if solver == "auto":
        solver = "dual" if M < N else "primal"
    if solver == "primal":
        G = Pw.T @ Pw / m_w + ridge * jnp.eye(N, dtype=dtype)
        Ginv, rank = _pinv_psd(G, rcond)
        W = W0 + Ginv @ (Pw.T @ Rw / m_w)
    elif solver == "dual":
        S = Pw @ Pw.T + m_w * ridge * jnp.eye(M, dtype=dtype)
        Sinv, rank = _pinv_psd(S, rcond)
        W = W0 + Pw.T @ (Sinv @ Rw)
    else:  # cholesky: needs ridge > 0; masked rows get a unit diagonal so S stays SPD.
        S = Pw @ Pw.T + m_w * ridge * jnp.eye(M, dtype=dtype)
        S = S + jnp.diag(jnp.where(w > 0, 0.0, 1.0).astype(dtype))
        L = jnp.linalg.cholesky(S)
        W = W0 + Pw.T @ jax.scipy.linalg.cho_solve((L, True), Rw)
        rank = jnp.minimum(count, N)
    return LstsqResult(W, jnp.minimum(rank, count), count)
