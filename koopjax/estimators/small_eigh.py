"""Element-wise symmetric eigen-decomposition and pseudo-inverse solve of many small matrices.

A parallel-ordered cyclic Jacobi method (Brent & Luk, 1985; Golub & Van Loan, *Matrix
Computations*, §8.5) written so that every operation is element-wise over a batch of
matrices: no LAPACK call, no per-matrix dispatch, no tiny matrix products. It suits the
``C × C`` dual Gram matrices of EDMD windows (``C = N_T`` of a few to a few tens), of which a
trajectory has thousands.

A sweep is ``C' - 1`` rounds (``C'`` = ``C`` rounded up to even, an odd size gets a decoupled
zero row and column). In a round the ``C'/2`` disjoint index pairs ``(2i, 2i + 1)`` are each
annihilated by one Jacobi rotation ``J = [[c, s], [-s, c]]`` with
``τ = (a_qq - a_pp) / 2a_pq``, ``t = sign(τ) / (|τ| + √(1 + τ²))``, ``c = 1/√(1 + t²)``,
``s = t c`` (``t = 0`` where ``a_pq = 0``, so decoupled rows are never mixed), then the
indices move by one fixed round-robin permutation, so that every pair meets once per sweep.
The rotations are accumulated into ``V`` with ``A₀ = V diag(λ) Vᵀ``. The number of sweeps
is fixed (static), which makes the cost and the compiled program independent of the data;
:func:`default_sweeps` gives counts that reach the working precision on spread-out and
rank-deficient spectra (a test measures the off-diagonal residual). One round is a handful
of array operations, so the compiled size does not grow with ``C`` or with the sweep count.

Two layouts: the public functions take a *leading* batch axis like ``numpy.linalg.eigh``
(``(..., C, C)``; also usable inside ``vmap``); the ``*_minor`` functions take the batch on
the *trailing* axes (``(C, C, ...)``), the layout the sliding-window kernel route builds, in
which every element-wise operation runs over contiguous memory.

Pseudo-inverse tolerance (``numpy.linalg.pinv`` semantics on the matrix given): eigenvalues
``≤ rcond · λ_max`` are discarded, and so are non-positive ones (the matrices are PSD Grams).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.errors import ShapeError


class EighResult(NamedTuple):
    """Eigen-decomposition ``A = V diag(λ) Vᵀ`` of a batch of symmetric matrices.

    Attributes:
      eigenvalues: ``(..., C)``, in no particular order (sort them if you need order).
      eigenvectors: ``(..., C, C)``, column ``i`` belongs to ``eigenvalues[..., i]``.
      off: ``(...)`` relative off-diagonal residual ``‖offdiag(VᵀAV)‖_F / ‖A‖_F`` of the last
        iterate (0 for a zero matrix); about ``eps`` once converged.
    """

    eigenvalues: jax.Array
    eigenvectors: jax.Array
    off: jax.Array


def default_sweeps(size: int, dtype) -> int:
    """Fixed number of Jacobi sweeps for ``size × size`` matrices in ``dtype``.

    Parallel-ordered Jacobi needs more sweeps as ``C`` grows; these counts reach a relative
    off-diagonal residual of about ``eps`` on random Gram matrices with eigenvalues spread over
    six decades and with repeated rows (measured: float64 ``C = 4, 6, 10, 16, 32`` converged
    after 4, 6, 7, 9, 15 sweeps).
    """
    if jnp.finfo(dtype).bits >= 64:
        return 5 + size // 3
    return 4 + (size + 3) // 4


def _round_robin(size: int) -> np.ndarray:
    """Static permutation ``σ`` with ``A ← A[σ][:, σ]`` moving to the next round's pairs."""
    def layout(players):
        return [p for i in range(size // 2) for p in (players[i], players[size - 1 - i])]
    players = list(range(size))
    nxt = [players[0], players[-1]] + players[1:-1]   # keep player 0, rotate the others
    where = {p: k for k, p in enumerate(layout(players))}
    return np.array([where[p] for p in layout(nxt)])


def _rotation(app, aqq, apq):
    """Jacobi rotation ``(c, s)`` annihilating ``a_pq``; ``t = 0`` where ``a_pq = 0``."""
    zero = apq == 0
    tau = (aqq - app) / (2 * jnp.where(zero, 1, apq))
    t = jnp.where(tau >= 0, 1, -1).astype(app.dtype) / (jnp.abs(tau) + jnp.sqrt(1 + tau * tau))
    t = jnp.where(zero, 0, t)
    c = jax.lax.rsqrt(1 + t * t)
    return c, t * c


def _rotate_columns(M, c, s):
    """``M ← M J`` for every pair of columns ``(2i, 2i + 1)``; ``M (R, C', B)``, ``c, s (C'/2, B)``."""
    R, C = M.shape[:2]
    M4 = M.reshape(R, C // 2, 2, -1)
    left, right = M4[:, :, 0], M4[:, :, 1]
    c, s = c[None], s[None]
    return jnp.stack([c * left - s * right, s * left + c * right], 2).reshape(R, C, -1)


def _diagonal(A):
    """``(C, C, B) -> (C, B)`` diagonal of every matrix."""
    return jnp.moveaxis(jnp.diagonal(A, axis1=0, axis2=1), -1, 0)


def jacobi_eigh_minor(A, *, sweeps: int | None = None) -> EighResult:
    """Jacobi eigen-decomposition of ``A (C, C, ...)`` (batch on the trailing axes).

    Args:
      A: ``(C, C, *batch)`` symmetric matrices (only symmetric input is meaningful).
      sweeps: static number of sweeps (``None``: :func:`default_sweeps`).

    Returns:
      :class:`EighResult` with ``eigenvalues (C, *batch)``, ``eigenvectors (C, C, *batch)``
      (``eigenvectors[:, i]`` is the vector of ``eigenvalues[i]``) and ``off (*batch)``.
      Pure and jittable; element-wise over the batch.
    """
    C, batch = A.shape[0], A.shape[2:]
    if A.shape[1] != C:
        raise ShapeError(f"jacobi_eigh_minor: A must be (C, C, ...); got {A.shape}")
    sweeps = default_sweeps(C, A.dtype) if sweeps is None else int(sweeps)
    A = A.reshape(C, C, -1)
    size = C + C % 2
    if size != C:   # a decoupled zero row/column; rotations never touch it (a_pq = 0)
        A = jnp.pad(A, ((0, 1), (0, 1), (0, 0)))
    sigma = _round_robin(size)
    rounds = sweeps * (size - 1)
    norm = jnp.sqrt(jnp.sum(A * A, axis=(0, 1)))
    V0 = jnp.broadcast_to(jnp.eye(size, dtype=A.dtype)[:, :, None], A.shape)

    def _round(_, AV):
        A, V = AV
        A5 = A.reshape(size // 2, 2, size // 2, 2, -1)
        c, s = _rotation(*(jnp.moveaxis(jnp.diagonal(A5[:, a, :, b], axis1=0, axis2=1), -1, 0)
                           for a, b in ((0, 0), (1, 1), (0, 1))))
        A = jnp.swapaxes(_rotate_columns(jnp.swapaxes(_rotate_columns(A, c, s), 0, 1), c, s), 0, 1)
        V = _rotate_columns(V, c, s)
        return A[sigma][:, sigma], V[:, sigma]

    A, V = jax.lax.fori_loop(0, rounds, _round, (A, V0), unroll=True if size <= 10 else 1)
    lam = _diagonal(A)
    off_diagonal = A * (1 - jnp.eye(size, dtype=A.dtype))[:, :, None]
    off = jnp.sqrt(jnp.sum(off_diagonal * off_diagonal, axis=(0, 1))) / jnp.where(norm > 0, norm, 1)
    if size != C:   # drop the padding pair: its final position follows from the permutation
        where = np.arange(size)
        for _ in range(rounds):
            where = where[sigma]
        keep = np.flatnonzero(where != C)
        lam, V = lam[keep], V[:C][:, keep]
    return EighResult(lam.reshape((C,) + batch), V.reshape((C, C) + batch), off.reshape(batch))


def jacobi_eigh(A, *, sweeps: int | None = None) -> EighResult:
    """Jacobi eigen-decomposition of ``A (..., C, C)`` — LAPACK-free ``numpy.linalg.eigh``.

    Args:
      A: ``(..., C, C)`` symmetric matrices.
      sweeps: static number of sweeps (``None``: :func:`default_sweeps`).

    Returns:
      :class:`EighResult` with ``eigenvalues (..., C)`` (unsorted), ``eigenvectors
      (..., C, C)`` and ``off (...)``. Pure, jittable and vmappable.
    """
    A = jnp.asarray(A)
    if A.ndim < 2 or A.shape[-1] != A.shape[-2]:
        raise ShapeError(f"jacobi_eigh: A must be (..., C, C); got {A.shape}")
    r = jacobi_eigh_minor(jnp.moveaxis(A, (-2, -1), (0, 1)), sweeps=sweeps)
    return EighResult(jnp.moveaxis(r.eigenvalues, 0, -1),
                      jnp.moveaxis(r.eigenvectors, (0, 1), (-2, -1)), r.off)


def _inverse_eigenvalues(lam, rcond):
    """``1/λ`` on kept eigenvalues (``λ > rcond · max λ`` and ``λ > 0``), 0 elsewhere; axis 0."""
    keep = (lam > rcond * jnp.max(lam, axis=0, keepdims=True)) & (lam > 0)
    return jnp.where(keep, 1 / jnp.where(keep, lam, 1), 0), jnp.sum(keep, axis=0)


def pinv_psd_solve_minor(S, R, rcond, *, sweeps: int | None = None):
    """``X = S† R`` for PSD ``S (C, C, ...)`` and ``R (C, k, ...)``, batch trailing.

    Args:
      S: ``(C, C, *batch)`` symmetric positive semi-definite matrices.
      R: ``(C, *rest)`` right-hand sides whose trailing axes broadcast against ``batch``
        (``(C, *batch)`` for one vector, ``(C, k, *batch)`` for ``k``).
      rcond: relative tolerance; eigenvalues ``≤ rcond · λ_max(S)`` are discarded.
      sweeps: static Jacobi sweeps (``None``: :func:`default_sweeps`).

    Returns:
      ``(X, rank)``: ``X`` shaped like ``R`` and ``rank (*batch)`` the kept eigenvalue count.
    """
    lam, V, _ = jacobi_eigh_minor(S, sweeps=sweeps)
    inv, rank = _inverse_eigenvalues(lam, rcond)
    extra = R.ndim - S.ndim + 1          # 0 for one vector per matrix, 1 for (C, k, ...)
    Vx = V.reshape(V.shape[:2] + (1,) * extra + V.shape[2:])
    inv = inv.reshape(inv.shape[:1] + (1,) * extra + inv.shape[1:])
    coef = jnp.sum(Vx * R[:, None], axis=0) * inv     # (C, *rest) = Vᵀ R scaled by λ†
    return jnp.sum(Vx * coef[None], axis=1), rank


def pinv_psd(S, rcond, *, sweeps: int | None = None):
    """Pseudo-inverse of PSD ``S (..., C, C)`` and its rank; LAPACK-free ``linalg`` drop-in.

    Args:
      S: ``(..., C, C)`` symmetric positive semi-definite matrices.
      rcond: relative tolerance; eigenvalues ``≤ rcond · λ_max(S)`` are discarded.
      sweeps: static Jacobi sweeps (``None``: :func:`default_sweeps`).

    Returns:
      ``(S†, rank)`` with shapes ``(..., C, C)`` and ``(...)``.
    """
    lam, V, _ = jacobi_eigh(S, sweeps=sweeps)
    inv, rank = _inverse_eigenvalues(jnp.moveaxis(lam, -1, 0), rcond)
    return (V * jnp.moveaxis(inv, 0, -1)[..., None, :]) @ jnp.swapaxes(V, -1, -2), rank
