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

The pseudo-inverse solve of a PSD matrix up to ``FACTORED_MAX`` takes a cheaper, factored
route (:func:`pinv_psd_solve_minor`): a diagonally pivoted Cholesky factor ``S = L Lᵀ``
(:func:`pivoted_cholesky_minor`), then one-sided Jacobi rotations of the columns of ``L``
until they are mutually orthogonal (:func:`one_sided_jacobi_minor`), ``L V = G`` with
``S = G Gᵀ``, so ``λ_i = ‖g_i‖²`` and ``S† R = Σ_kept g_i (g_iᵀ R) / λ_i²`` — no
eigenvector matrix is accumulated. The pivoting orders the columns so that the rotations
converge in fewer sweeps than the two-sided method (Drmač & Veselić, SIAM J. Matrix Anal.
Appl. 29, 2008: Jacobi on a pivoted triangular factor), and each rotation touches two columns
of ``L`` instead of two rows and two columns of ``S`` plus ``V``. Its sweeps stop by a rule, not
a fixed count (:func:`one_sided_jacobi_minor`): ridge-shifted low-rank Grams (clusters of equal
eigenvalues) needed up to twice the sweeps of spread spectra, so no fixed count is both fast
and right on all data; the compiled program is still the same for any data.

Written for XLA CPU: every sum over a *leading* (non-contiguous) axis is spelled as one product
per row added up (:func:`dot_rows`); ``jnp.sum`` over that axis compiled to code 20-30x slower
on jaxlib 0.10.2 for ``(10, 5, 12,800)`` float32 arrays (``experiments/bench_exact_route.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.errors import ShapeError

# Largest size whose pseudo-inverse solve takes the factored route (pivoted Cholesky + one-sided
# Jacobi); larger sizes take the two-sided method, whose compiled size does not grow with C.
FACTORED_MAX = 16
# Largest size whose one-sided sweep is unrolled (static column slices, every round written out):
# 1.8x faster than a round loop with a column permutation at C = 10, but its compile time grows
# as C³ (measured 0.9 / 3.2 s at C = 5 / 10 against 0.3 s for the loop at any C, 2-core machine).
SLICED_MAX = 6


class PinvSolve(NamedTuple):
    """A pseudo-inverse solve ``S† R`` of :func:`pinv_psd_solve_minor`.

    Attributes:
      x: shaped like ``R``.
      rank: ``(*batch)`` int, eigenvalues kept (with a positive ``shift``, the data's rank by
        ``rcond``).
      resolved: ``(*batch)`` int, eigenvalues of ``S`` above its rounding level
        ``C · eps · λ_max`` (a regularised ``S`` of ``c`` valid rows that resolves fewer than
        ``c`` holds a ridge below the precision).
    """

    x: jax.Array
    rank: jax.Array
    resolved: jax.Array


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


def factored_tolerance(size: int, dtype) -> float:
    """Column-cosine tolerance ``4 C eps`` at which the one-sided rotations stop.

    A dot product of two length-``C`` columns carries a relative rounding error of about
    ``C eps``, so a smaller tolerance could stall on columns that are orthogonal to working
    precision.
    """
    return 4.0 * max(size, 2) * float(jnp.finfo(dtype).eps)


def max_factored_sweeps(size: int) -> int:
    """Cap ``2 C + 10`` on the sweeps of the factored route's stopping rule.

    Measured with the rule (float64, sweeps run including the last, checking one): Grams with
    spread-out spectra stopped after 4-7 sweeps at ``C = 3 .. 16``, ridge-shifted low-rank Grams
    (a cluster of equal eigenvalues) after up to 11 at ``C = 10`` and 12 at ``C = 16``; the
    cap (30 at ``C = 10``) was never the binding rule on any of them.
    """
    return 2 * size + 10


def dot_rows(a, b):
    """``Σ_i a[i] * b[i]`` over the leading axis, one product per row (see the module note)."""
    return sum(a[i] * b[i] for i in range(a.shape[0]))


def max_rows(a):
    """``max_i a[i]`` over the leading axis, row by row (see the module note)."""
    out = a[0]
    for i in range(1, a.shape[0]):
        out = jnp.maximum(out, a[i])
    return out


def pivoted_cholesky_minor(S):
    """Diagonally pivoted Cholesky factor of PSD ``S (C, C, B)``, batch trailing.

    Step ``j`` takes the largest remaining diagonal entry ``d_p`` of the Schur complement as
    pivot and stores ``l = R[:, p] / √d_p`` as column ``j`` of ``L`` (so ``L`` is lower
    triangular up to a row permutation, ``S = L Lᵀ``). A pivot ``d_p <= C · eps · max diag(S)``
    (rounding level, LAPACK ``?pstrf``'s default tolerance) ends the factorisation for that
    matrix: the remaining columns are zero. Rows of ``S`` that are exactly zero stay exactly
    zero in ``L``.

    Args:
      S: ``(C, C, B)`` symmetric positive semi-definite matrices.

    Returns:
      ``L (C, C, B)``.
    """
    C = S.shape[0]
    d0 = jnp.stack([S[i, i] for i in range(C)])
    tol = C * jnp.finfo(S.dtype).eps * max_rows(d0)
    rows = jnp.arange(C)[:, None]

    def _step(j, carry):
        R, d, L = carry
        dp, p = d[0], jnp.zeros(d.shape[1:], jnp.int32)
        for i in range(1, C):    # first index of the largest remaining pivot
            better = d[i] > dp
            dp, p = jnp.where(better, d[i], dp), jnp.where(better, i, p)
        col = jnp.take_along_axis(R, jnp.broadcast_to(p[None, None], (C, 1) + p.shape), axis=1)[:, 0]
        ok = dp > tol
        l = col * jnp.where(ok, jax.lax.rsqrt(jnp.where(ok, dp, 1)), 0)[None]
        R = R - l[:, None] * l[None]
        d = jnp.where(rows == p[None], -jnp.inf, d - l * l)     # a pivot is never taken twice
        return R, d, jax.lax.dynamic_update_index_in_dim(L, l, j, 1)

    return jax.lax.fori_loop(0, C, _step, (S, d0, jnp.zeros_like(S)))[2]


def _round_robin_pairs(size: int) -> list:
    """Per round of a sweep, the column pairs ``(p, q)`` the round-robin order rotates.

    The same tournament as :func:`_round_robin`, but the columns stay in place and the pairs
    move (after ``size - 1`` rounds every pair has met once and the order is back at the start).
    """
    sigma = _round_robin(size)
    position = np.arange(size)
    rounds = []
    for _ in range(size - 1):
        rounds.append([(int(position[2 * i]), int(position[2 * i + 1])) for i in range(size // 2)])
        position = position[sigma]
    return rounds


def one_sided_jacobi_minor(G, *, sweeps: int | None = None, tol: float | None = None):
    """Rotates the columns of ``G (R, C, B)`` until they are mutually orthogonal (batch trailing).

    Parallel-ordered one-sided (Hestenes) Jacobi: in every round the disjoint column pairs of
    the round-robin order (:func:`_round_robin_pairs`) are each rotated by ``J`` from
    :func:`_rotation` on ``(‖g_p‖², ‖g_q‖², g_p·g_q)``, which makes the pair orthogonal.
    ``G Gᵀ`` is unchanged (``J`` is orthogonal). An odd ``C`` gets a zero column. Up to
    ``SLICED_MAX`` the rounds of a sweep are written out on static column slices (fastest);
    above, one round is the body of a loop that rotates the pairs ``(2i, 2i + 1)`` and then
    permutes the columns to the next round's pairs (compiled size independent of ``C``), so
    the columns come out in a permuted order (the rotated ``G`` is only used as a set of columns).

    Stopping: with ``sweeps=None``, sweeps run until one in which every rotated pair had
    ``|cos(g_p, g_q)| <= tol`` before its rotation (over the whole batch; that sweep changed
    ``G`` by rounding level), at most :func:`max_factored_sweeps`. The compiled program is the
    same for any data; the run time follows the hardest matrix in the batch. A static
    ``sweeps`` runs exactly that many.

    Args:
      G: ``(R, C, B)``.
      sweeps: static number of sweeps, or ``None`` for the stopping rule.
      tol: cosine tolerance of the stopping rule (``None``: :func:`factored_tolerance`).

    Returns:
      ``(G V, sweeps_run, cos)``: ``G V (R, C', B)`` (``C'`` = ``C`` rounded up to even) with
      nearly orthogonal columns, the number of sweeps run ``()`` and the largest column cosine
      met in the last sweep ``()`` (over the batch).
    """
    C = G.shape[1]
    size = C + C % 2
    if size != C:
        G = jnp.pad(G, ((0, 0), (0, 1), (0, 0)))
    tol = factored_tolerance(C, G.dtype) if tol is None else tol
    R = G.shape[0]

    def _track(cos, pp, qq, pq):   # the largest |cos(g_p, g_q)| met so far in this sweep
        nn = pp * qq
        return jnp.maximum(cos, jnp.abs(pq) * jax.lax.rsqrt(jnp.where(nn > 0, nn, 1)) * (nn > 0))

    if size <= SLICED_MAX:     # every round written out on static column slices
        rounds = _round_robin_pairs(size)

        def _rounds(G, cos):
            for pairs in rounds:
                cols = [G[:, j] for j in range(size)]
                for p, q in pairs:
                    left, right = cols[p], cols[q]
                    pp, qq, pq = dot_rows(left, left), dot_rows(right, right), dot_rows(left, right)
                    cos = _track(cos, pp, qq, pq)
                    c, s = _rotation(pp, qq, pq)
                    c, s = c[None], s[None]
                    cols[p], cols[q] = c * left - s * right, s * left + c * right
                G = jnp.stack(cols, 1)
            return G, cos
    else:                      # one round per loop step: pairs (2i, 2i + 1), then the permutation
        sigma = _round_robin(size)

        def _round(_, carry):
            G, cos = carry
            G4 = G.reshape(R, size // 2, 2, -1)
            left, right = G4[:, :, 0], G4[:, :, 1]
            pp, qq, pq = dot_rows(left, left), dot_rows(right, right), dot_rows(left, right)
            cos = _track(cos, pp, qq, pq)
            c, s = _rotation(pp, qq, pq)
            c, s = c[None], s[None]
            G = jnp.stack([c * left - s * right, s * left + c * right], 2).reshape(G.shape)
            return G[:, sigma], cos

        def _rounds(G, cos):
            G, cos = jax.lax.fori_loop(0, size - 1, _round, (G, jnp.broadcast_to(cos, (size // 2,) + cos.shape)))
            return G, max_rows(cos)

    def _sweep(carry):
        k, G, _ = carry
        G, cos = _rounds(G, jnp.zeros(G.shape[2:], G.dtype))
        return k + 1, G, jnp.max(cos)

    start = (jnp.int32(0), G, jnp.asarray(jnp.inf, G.dtype))
    if sweeps is not None:
        k, G, cos = jax.lax.fori_loop(0, int(sweeps), lambda _, carry: _sweep(carry), start)
    else:
        limit = max_factored_sweeps(C)
        k, G, cos = jax.lax.while_loop(lambda carry: (carry[0] < limit) & (carry[2] > tol), _sweep, start)
    return G, k, cos


def _factored_solve(S, R, rcond, sweeps, shift):
    """``S† R`` and the rank by the factored route; ``S (C, C, B)``, ``R (C, k, B)``, ``shift (B,)`` or None."""
    C = S.shape[0]
    G = one_sided_jacobi_minor(pivoted_cholesky_minor(S), sweeps=sweeps)[0]                           # (C, C', B)
    # Barriers after λ and after Gᵀ R: without them XLA CPU fused each stage into every consumer
    # (recomputing it once per row) and the last steps took 10x the time of the rotations.
    G, lam = jax.lax.optimization_barrier((G, dot_rows(G, G)))                # lam (C', B)
    inv, rank, resolved = _inverse_eigenvalues(lam, rcond, C, shift)
    coef = sum(G[i][:, None] * R[i][None] for i in range(C)) * (inv * inv)[:, None]  # (C', k, B) = Gᵀ R / λ²
    G, coef = jax.lax.optimization_barrier((G, coef))   # else fused (recomputed) into every row of X
    X = jnp.stack([dot_rows(G[i][:, None], coef) for i in range(C)])          # (C, k, B)
    return X, rank, resolved


def _inverse_eigenvalues(lam, rcond, size, shift=None):
    """``1/λ`` on kept eigenvalues, 0 elsewhere, the rank and the resolved count; axis 0.

    Without ``shift``: kept when ``λ > rcond · max λ`` and ``λ > 0``; the rank counts them.
    With ``shift`` (``(B,)``, the ridge already on the matrix's diagonal, so ``μ = λ - shift``
    are the data's eigenvalues): for ``shift > 0`` the ridge rule of
    :func:`koopjax.estimators.linalg.weighted_lstsq` — every ``λ > 0`` is kept unless both
    ``μ`` and ``shift`` are under the precision floor ``eps · max μ`` — and the rank is the
    data's, ``μ > rcond · max μ``; for ``shift = 0`` the rule without it.

    Up to ``FACTORED_MAX`` rows the reductions are written row by row (see the module note);
    above, as ``jnp`` reductions, so the compiled size does not grow with the size.
    """
    small = len(lam) <= FACTORED_MAX
    top_of = lambda a: max_rows(a)[None] if small else jnp.max(a, axis=0, keepdims=True)
    count_of = lambda k: sum(k[i].astype(jnp.int32) for i in range(len(k))) if small else jnp.sum(k, axis=0)
    keep = (lam > rcond * top_of(lam)) & (lam > 0)
    rank_keep = keep
    if shift is not None:
        shift = jnp.asarray(shift, lam.dtype)[None]
        mu = lam - shift
        mu_top = top_of(lam) - shift
        floor = jnp.finfo(lam.dtype).eps * mu_top
        ridged = (lam > 0) & ((mu > floor) | (shift > floor))
        data = (mu > rcond * mu_top) & (mu > 0) & (lam > 0)
        keep = jnp.where(shift > 0, ridged, keep)
        rank_keep = jnp.where(shift > 0, data, rank_keep)
    resolved = count_of((lam > size * jnp.finfo(lam.dtype).eps * top_of(lam)) & (lam > 0))
    return jnp.where(keep, 1 / jnp.where(keep, lam, 1), 0), count_of(rank_keep), resolved


def pinv_psd_solve_minor(S, R, rcond, *, shift=None, sweeps: int | None = None):
    """``X = S† R`` for PSD ``S (C, C, ...)`` and ``R (C, k, ...)``, batch trailing.

    ``C <= FACTORED_MAX`` takes the factored route (pivoted Cholesky, then one-sided Jacobi;
    see the module note), larger ``C`` the two-sided :func:`jacobi_eigh_minor`; both discard
    eigenvalues ``≤ rcond · λ_max``. On the factored route, directions whose Cholesky pivot
    is at rounding level (``≤ C · eps · max diag S``) are dropped before the rotations, so an
    ``rcond`` below ``C · eps`` acts as that.

    A regularised Gram ``S = S_0 + shift · I`` (on its non-padding rows) passes ``shift``: the
    cut-off is then :func:`koopjax.estimators.linalg.weighted_lstsq`'s ridge rule on the data
    eigenvalues ``λ - shift`` (nothing cut unless both they and the shift are under one ulp
    of the largest; ``rcond`` cutting ``S`` itself dropped directions the ridge resolves), and
    the rank is the data's by ``rcond``.

    Args:
      S: ``(C, C, *batch)`` symmetric positive semi-definite matrices.
      R: ``(C, *rest)`` right-hand sides whose trailing axes broadcast against ``batch``
        (``(C, *batch)`` for one vector, ``(C, k, *batch)`` for ``k``).
      rcond: relative tolerance; eigenvalues ``≤ rcond · λ_max(S)`` are discarded.
      shift: ``(*batch)`` ridge already on ``S``'s diagonal (``None`` or 0: plain ``S†``).
      sweeps: static Jacobi sweeps (``None``: the factored route's stopping rule, see
        :func:`one_sided_jacobi_minor`, or :func:`default_sweeps` above ``FACTORED_MAX``).

    Returns:
      :class:`PinvSolve` ``(x, rank, resolved)``.
    """
    C, batch = S.shape[0], S.shape[2:]
    extra = R.ndim - S.ndim + 1          # 0 for one vector per matrix, 1 for (C, k, ...)
    if C <= FACTORED_MAX:
        Rb = jnp.broadcast_to(R, (C,) + R.shape[1:1 + extra] + batch)
        k = int(np.prod(Rb.shape[1:1 + extra], dtype=int))
        Rf = Rb.reshape((C, k, -1)) if extra else Rb.reshape((C, 1, -1))
        flat = None if shift is None else jnp.broadcast_to(shift, batch).reshape(-1)
        X, rank, resolved = _factored_solve(S.reshape(C, C, -1), Rf, rcond, sweeps, flat)
        return PinvSolve(X.reshape(Rb.shape), rank.reshape(batch), resolved.reshape(batch))
    lam, V, _ = jacobi_eigh_minor(S, sweeps=sweeps)
    inv, rank, resolved = _inverse_eigenvalues(lam, rcond, C, None if shift is None else jnp.broadcast_to(shift, batch))
    Vx = V.reshape(V.shape[:2] + (1,) * extra + V.shape[2:])
    inv = inv.reshape(inv.shape[:1] + (1,) * extra + inv.shape[1:])
    coef = jnp.sum(Vx * R[:, None], axis=0) * inv     # (C, *rest) = Vᵀ R scaled by λ†
    return PinvSolve(jnp.sum(Vx * coef[None], axis=1), rank, resolved)


def pinv_psd(S, rcond, *, sweeps: int | None = None):
    """Pseudo-inverse of PSD ``S (..., C, C)`` and its rank; LAPACK-free ``linalg`` drop-in.

    Args:
      S: ``(..., C, C)`` symmetric positive semi-definite matrices.
      rcond: relative tolerance; eigenvalues ``≤ rcond · λ_max(S)`` are discarded.
      sweeps: static Jacobi sweeps (``None``: by route, see :func:`pinv_psd_solve_minor`).

    Returns:
      ``(S†, rank)`` with shapes ``(..., C, C)`` and ``(...)``.
    """
    S = jnp.asarray(S)
    C, batch = S.shape[-1], S.shape[:-2]
    Sm = jnp.moveaxis(S, (-2, -1), (0, 1))
    eye = jnp.broadcast_to(jnp.eye(C, dtype=S.dtype).reshape((C, C) + (1,) * len(batch)), (C, C) + batch)
    X, rank, _ = pinv_psd_solve_minor(Sm, eye, rcond, sweeps=sweeps)
    return jnp.moveaxis(X, (0, 1), (-2, -1)), rank
