"""The sliding-window kernel route: every step's EDMD refit of a trajectory at once.

The window fit has the dual form (see :mod:`koopjax.estimators.linalg`)
``W = W_0 + Ψ_wᵀ α`` with ``α = (Ψ_w Ψ_wᵀ + M_w λ I)† (Y_w - Ψ_w W_0)``, and the prediction at
step ``t`` needs only inner products ``Ψ(x_t, u_t) · Ψ(x_j, u_j)`` with the window's samples.
Consecutive windows share all but one sample, so all inner products a trajectory needs sit
in a band ``G_k[t] = Ψ_t · Ψ_{t-k}``, ``k = 0 .. capacity``, computed once (``O(T · C · N)``
instead of ``O(T · C² · N)``); every window's ``C × C`` dual Gram ``S`` is read from it (static
slices for the exact route up to ``C = SLICED_WINDOWS_MAX``, a gather otherwise).
The prediction ``k_tᵀ S† R`` needs one solve with the single right-hand side ``k_t`` (``S``
is symmetric), not ``n``. Every solve is element-wise over *all windows* (the time axis is
the vector axis, arrays ``(C, C, T)``): no per-window LAPACK call, no tiny matrix products.

Two solvers:

* ``"cholesky"`` (ridge ``λ > 0``): a Cholesky factorisation, written out entry by entry
  for ``C <= UNROLL_MAX`` (fastest) and as a ``fori_loop`` over columns above, so the
  compiled program stays small for any capacity;
* ``"jacobi"`` (any ``λ >= 0``; ``λ = 0`` is the paper's ``G†``): the pseudo-inverse by the
  element-wise solvers of :mod:`koopjax.estimators.small_eigh` (a pivoted Cholesky factor
  made orthogonal by one-sided Jacobi rotations up to ``C = 16``, a two-sided Jacobi
  eigen-solver above). Eigenvalues of
  ``S`` at most ``rcond · λ_max(S)`` are discarded (``numpy.linalg.pinv`` semantics on the
  Gram; the non-zero eigenvalues of ``S`` are ``M_w`` times those of ``G``, so this is
  ``pinv(G, rcond)``), with ``rcond`` defaulting to ``default_rcond(dtype, N)``, ``N`` the
  number of features. Padding slots (beyond ``N_T``, or masked pairs) are zero rows and
  columns of ``S``: their eigenvalue 0 is discarded and never enters ``λ_max`` or the rank,
  so the answer does not depend on the capacity. With ``λ > 0`` the cut-off is the per-window
  routes' ridge rule on the data's eigenvalues (nothing is cut above the precision floor), and
  window samples that ``S + M_w λ I`` does not resolve (eigenvalues under ``C · eps`` of its
  largest) are counted in ``dropped`` as the Cholesky's are. Its prediction ``kᵀ(S + M_w λ I)⁻¹R``
  carries the rounding of the inner products at that matrix's condition, so
  ``online_predictions(method="auto")`` sends ``solver="dual"`` with a ridge to the
  per-window route instead.

The result equals :func:`koopjax.estimators.linalg.weighted_lstsq` with the same ridge and
prior for every window (tests check it). It cannot carry a prior toward the *previous*
window (no sequential state); use ``online_predictions(..., method="scan")`` for that.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from koopjax.dictionaries.base import Dictionary
from koopjax.errors import ConfigError
from koopjax.estimators.linalg import default_rcond
from koopjax.estimators.small_eigh import pinv_psd_solve_minor

KERNEL_SOLVERS = ("auto", "cholesky", "jacobi")
# Largest capacity whose Cholesky is unrolled entry by entry. Unrolled runs 2-2.5x faster than
# the column loop at C = 8..16 (vmapped, 64 trials x 200 steps, float32), but its compile time
# grows as C³ (about 3 s at C = 4, 7 s at 8, 12-21 s at 12..16 on a loaded 2-core machine),
# while the loop compiles in 1-4 s at any C. 10 covers the paper's N_T = 3, 5, 10.
UNROLL_MAX = 10
# Largest capacity whose exact-route windows are assembled from static slices (see _windows).
SLICED_WINDOWS_MAX = 6


class KernelOnlineResult(NamedTuple):
    """One-step online predictions of the kernel route and the rank each window kept.

    Attributes:
      predictions: ``(T + 1, n)``, aligned as :func:`koopjax.online.online_predictions`.
      rank: ``(T + 1,)`` int, the numerical rank of the window's weighted data by ``rcond``
        for ``"jacobi"`` (with or without a ridge, as the per-window routes report it); the
        valid pair count, at most ``N``, for ``"cholesky"``; row ``t + 1`` belongs to the
        window predicting ``x_{t+1}``, row 0 is 0.
      dropped: ``(T + 1,)`` int, window samples the window's Gram plus ``M λ I`` does not
        resolve at this precision (a ridge below the dtype's resolution): dropped pivots for
        ``"cholesky"`` (:func:`_inverse_pivot`), unresolved eigenvalues for ``"jacobi"`` with
        a ridge; 0 for ``"jacobi"`` at ``λ = 0``, whose cut-off is the pseudo-inverse's own.
    """

    predictions: jax.Array
    rank: jax.Array
    dropped: jax.Array


class _Windows(NamedTuple):
    S: jax.Array      # (C, C, T) weighted dual Gram w_a w_b Ψ_{j_a}·Ψ_{j_b} of every window
    k: jax.Array      # (C, T) w_a Ψ_t·Ψ_{j_a}
    w: jax.Array      # (C, T) slot weights (0 = padding or masked pair)
    Y: jax.Array      # (C, T, n) normalised targets (minus the prior's) of every slot
    m_w: jax.Array    # (T,) total weight of every window


def _windows(Psi, Y, v, n_t, C: int, sliced: bool) -> _Windows:
    """Every window's system from the band; slot ``a`` at step ``t`` is pair ``t - C + a``.

    ``sliced`` builds it from static slices (one shifted copy per lag and slot; 1.3-1.8x faster
    at run time, measured on the exact route at C = 3 / 5, but 0.5-1.4 s longer to compile at
    C = 5 / 10), otherwise by gathers, whose compiled size does not grow with ``C``; both give
    the same numbers.
    """
    if sliced:
        return _windows_sliced(Psi, Y, v, n_t, C)
    T, N = Psi.shape
    steps = jnp.arange(T)
    slots = jnp.arange(C)
    Psi_pad = jnp.concatenate([jnp.zeros((C, N), Psi.dtype), Psi * v[:, None]])
    # band[k, t] = Ψ_t · Ψ_{t-k} over valid pairs (the current row t is never masked).
    lag = jnp.arange(C + 1)
    band = jnp.sum(Psi[None] * Psi_pad[steps[None] + C - lag[:, None]], axis=-1)          # (C+1, T)
    band_pad = jnp.concatenate([jnp.zeros((C + 1, C), band.dtype), band], axis=1)
    hi = jnp.maximum(slots[:, None], slots[None])
    gram = band_pad[jnp.abs(slots[:, None] - slots[None])[:, :, None], steps[None, None] + hi[:, :, None]]
    v_pad = jnp.concatenate([jnp.zeros((C,), v.dtype), v])
    w = v_pad[slots[:, None] + steps[None]] * (slots >= C - n_t)[:, None].astype(v.dtype)     # (C, T)
    Y_pad = jnp.concatenate([jnp.zeros((C,) + Y.shape[1:], Y.dtype), Y])
    return _Windows(S=gram * w[:, None] * w[None], k=w * band[C - slots], w=w,
                    Y=Y_pad[slots[:, None] + steps[None]], m_w=jnp.sum(w, axis=0))


def _windows_sliced(Psi, Y, v, n_t, C: int) -> _Windows:
    """:func:`_windows` by static slices, for small ``C`` (a few times faster on XLA CPU)."""
    T, N = Psi.shape
    past = jnp.concatenate([jnp.zeros((C, N), Psi.dtype), Psi * v[:, None]])       # (T + C, N)
    # band[k][t] = Ψ_t · Ψ_{t-k} over valid pairs (a sum over the contiguous feature axis).
    band = [jnp.sum(Psi * past[C - k:C - k + T], axis=-1) for k in range(C + 1)]
    band_pad = [jnp.concatenate([jnp.zeros((C,), Psi.dtype), b]) for b in band]
    v_pad = jnp.concatenate([jnp.zeros((C,), v.dtype), v])
    Y_pad = jnp.concatenate([jnp.zeros((C,) + Y.shape[1:], Y.dtype), Y])
    w = [v_pad[a:a + T] * jnp.asarray(a >= C - n_t, v.dtype) for a in range(C)]
    S = [[band_pad[abs(a - b)][max(a, b):max(a, b) + T] * w[a] * w[b] for b in range(C)] for a in range(C)]
    return _Windows(S=jnp.stack([jnp.stack(row) for row in S]), k=jnp.stack([w[a] * band[C - a] for a in range(C)]),
                    w=jnp.stack(w), Y=jnp.stack([Y_pad[a:a + T] for a in range(C)]), m_w=sum(w))


def _inverse_pivot(d, tol):
    """``(1 / sqrt(d), dropped)``: the inverse of a resolved pivot, 0 for one at or below ``tol``.

    The pivot ``d_j`` is the squared distance of window sample ``j`` (plus its ridge) from the
    span of the earlier ones. At or below ``tol = C · eps · max_a S_aa`` over the window's
    valid slots (the rounding of the pivot's own computation; a larger, pseudo-inverse-like
    cut-off measurably lost accuracy on windows that were fine, FASTER log, float32) that
    sample adds nothing the precision can resolve (the Gram plus ``M λ I`` is singular in
    floating point, as with a ridge below float32's resolution): its coefficient is set to
    zero instead of a NaN (``d < 0``) or a blow-up (``d ≈ 0``). That keeps the answer finite,
    not right: dropping a window *sample* is not the pseudo-inverse's dropping of a direction
    (FASTER rows 1000-3000, float32, ridge 1e-8: d 2.96e-3 / 6.09e-2 / 1.63 mm² at ``N_T`` = 5 /
    10 / 20 against 6.87e-4 / 2.31e-4 / 1.30e-4 in float64), which is why ``dropped`` (the
    int32 flag of that case) makes ``online_predictions`` warn and, under ``method="auto"``,
    recompute those calls on the per-window route.
    """
    kept = d > tol
    return jnp.where(kept, jax.lax.rsqrt(jnp.where(kept, d, 1.0)), 0.0), (~kept).astype(jnp.int32)


def _cholesky_solve(S, r, tol):
    """Solves ``S β = r`` for all windows at once; ``S[a][b]``, ``r[a]`` and ``tol`` are ``(T,)`` arrays.

    Returns ``(β, dropped)``: ``β`` a list of ``(T,)``, ``dropped (T,)`` the slots whose pivot
    :func:`_inverse_pivot` dropped, per window.
    """
    C = len(S)
    L = [[None] * C for _ in range(C)]
    inv_diag = [None] * C
    dropped = jnp.zeros(S[0][0].shape, jnp.int32)
    for j in range(C):
        d = S[j][j]
        for k in range(j):
            d = d - L[j][k] * L[j][k]
        inv_diag[j], drop_j = _inverse_pivot(d, tol)
        dropped = dropped + drop_j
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
    return x, dropped


def _cholesky_solve_looped(S, r, tol):
    """``S β = r`` with ``S (C, C, T)``, ``r (C, T)``, ``tol (T,)``: column loops, compiled size independent of ``C``.

    Returns ``(β (C, T), dropped (T,))`` as :func:`_cholesky_solve`.
    """
    C = S.shape[0]
    below = jnp.arange(C)[:, None]

    def _column(j, carry):   # left-looking: column j of the strictly lower L and 1/L_jj
        L, inv, dropped = carry
        row = jax.lax.dynamic_index_in_dim(L, j, 0, keepdims=False)                        # L[j, :]
        col = jax.lax.dynamic_index_in_dim(S, j, 1, keepdims=False) - jnp.sum(L * row[None], axis=1)
        d = jax.lax.dynamic_index_in_dim(col, j, 0)                                        # (1, T)
        inv_j, drop_j = _inverse_pivot(d, tol[None])
        L = jax.lax.dynamic_update_index_in_dim(L, jnp.where(below > j, col * inv_j, 0), j, 1)
        return L, jax.lax.dynamic_update_index_in_dim(inv, inv_j, j, 0), dropped + drop_j[0]

    L, inv, dropped = jax.lax.fori_loop(
        0, C, _column, (jnp.zeros_like(S), jnp.zeros_like(r), jnp.zeros(r.shape[1:], jnp.int32)))

    def _forward(i, z):      # z_i = (r_i - Σ_{k<i} L_ik z_k) / L_ii
        s = jax.lax.dynamic_index_in_dim(r, i, 0) - jnp.sum(
            jax.lax.dynamic_index_in_dim(L, i, 0, keepdims=False) * z, axis=0, keepdims=True)
        return jax.lax.dynamic_update_index_in_dim(z, s * jax.lax.dynamic_index_in_dim(inv, i, 0), i, 0)

    def _backward(step, x):  # x_i = (z_i - Σ_{k>i} L_ki x_k) / L_ii, i = C-1 .. 0
        i = C - 1 - step
        s = jax.lax.dynamic_index_in_dim(z, i, 0) - jnp.sum(
            jax.lax.dynamic_index_in_dim(L, i, 1, keepdims=False) * x, axis=0, keepdims=True)
        return jax.lax.dynamic_update_index_in_dim(x, s * jax.lax.dynamic_index_in_dim(inv, i, 0), i, 0)

    z = jax.lax.fori_loop(0, C, _forward, jnp.zeros_like(r))
    return jax.lax.fori_loop(0, C, _backward, jnp.zeros_like(r)), dropped


def _zero(ridge) -> bool:
    return isinstance(ridge, (int, float)) and ridge == 0


def _solver_for(solver: str, ridge) -> str:
    if solver not in KERNEL_SOLVERS:
        raise ConfigError(f"kernel route: solver must be one of {KERNEL_SOLVERS}; got {solver!r}")
    static_ridge = isinstance(ridge, (int, float))
    if solver == "auto":   # a traced ridge is taken to be positive (the caller's contract)
        return "jacobi" if static_ridge and ridge <= 0 else "cholesky"
    if solver == "cholesky" and static_ridge and ridge <= 0:
        raise ConfigError(f"kernel route: solver='cholesky' needs ridge > 0; got {ridge!r} "
                          "(use solver='jacobi' for the pseudo-inverse)")
    return solver


def kernel_online_fit(dictionary: Dictionary, X, U, n_t, *, capacity: int, ridge=0.0,
                      prior_readout=None, rcond=None, solver: str = "auto") -> KernelOnlineResult:
    """One-step online predictions and ranks for every step of a trajectory (pure; jit/vmap it).

    Args:
      dictionary: an EDMD dictionary with inputs.
      X: ``(T + 1, n)`` states (NaN allowed); U: ``(T, m)`` inputs.
      n_t: ``()`` window length, ``1 <= n_t <= capacity`` (traced ok).
      capacity: static window capacity ``C``.
      ridge: Tikhonov weight ``λ >= 0`` (as in ``weighted_lstsq``; traced ok with
        ``solver="cholesky"`` or ``"jacobi"``).
      prior_readout: optional fixed ``(N, n)`` readout to regularise toward.
      rcond: relative eigenvalue cut-off of the ``"jacobi"`` pseudo-inverse (``None``:
        ``default_rcond(dtype, N)``, ``N = dictionary.dim``).
      solver: ``"cholesky"`` (needs ``λ > 0``), ``"jacobi"`` (pseudo-inverse, any ``λ``) or
        ``"auto"`` (``"jacobi"`` for a Python ``ridge <= 0``, else ``"cholesky"``); static.

    Returns:
      :class:`KernelOnlineResult`.
    """
    solver = _solver_for(solver, ridge)
    X = jnp.asarray(X)
    U = jnp.asarray(U, X.dtype)
    C = capacity
    cur_ok = jnp.all(jnp.isfinite(X[:-1]), -1) & jnp.all(jnp.isfinite(U), -1)
    pair_ok = cur_ok & jnp.all(jnp.isfinite(X[1:]), -1)
    Xc = jnp.where(cur_ok[:, None], X[:-1], 0.0)
    Uc = jnp.where(cur_ok[:, None], U, 0.0)
    Psi = jax.vmap(dictionary.lift)(Xc, Uc)                       # (T, N), row t = Ψ(x_t, u_t)
    Y = dictionary.normalize_state(jnp.where(pair_ok[:, None], X[1:], 0.0))
    if prior_readout is not None:
        Y = Y - Psi @ prior_readout
    # Static slices only where the window assembly is a large share of the cost: the exact
    # route's solve is cheap at small C, the unrolled Cholesky's compile already dominates.
    win = _windows(Psi, Y, pair_ok.astype(X.dtype), n_t, C, sliced=solver == "jacobi" and C <= SLICED_WINDOWS_MAX)
    eye = jnp.eye(C, dtype=X.dtype)[:, :, None]
    ridge_diag = (win.m_w * ridge)[None] * win.w                 # (C, T), zero on padding slots
    if solver == "jacobi":
        rcond = default_rcond(X.dtype, dictionary.dim) if rcond is None else rcond
        shift = None if _zero(ridge) else win.m_w * ridge
        beta, rank, resolved = pinv_psd_solve_minor(win.S + eye * ridge_diag[None], win.k, rcond, shift=shift)
        if shift is None:
            dropped = jnp.zeros_like(rank)
        else:   # samples the regularised Gram does not resolve: the ridge is below the precision
            valid = jnp.sum(win.w > 0, axis=0)
            dropped = jnp.where(shift > 0, jnp.maximum(valid - resolved, 0), 0).astype(rank.dtype)
    else:   # padding slots get a unit diagonal so S stays SPD; they do not couple to the rest
        S = win.S + eye * (ridge_diag + (1.0 - win.w))[None]
        diag = jnp.diagonal(win.S, axis1=0, axis2=1).T + ridge_diag                          # (C, T)
        tol = C * jnp.finfo(X.dtype).eps * jnp.max(diag, axis=0)   # padding slots' unit diagonal excluded
        if C <= UNROLL_MAX:
            beta, dropped = _cholesky_solve([[S[a, b] for b in range(C)] for a in range(C)],
                                            [win.k[a] for a in range(C)], tol)
            beta = jnp.stack(beta)
        else:
            beta, dropped = _cholesky_solve_looped(S, win.k, tol)
        # a dropped pivot is a sample the window's Gram does not resolve at this precision
        rank = jnp.minimum(jnp.sum(win.w > 0, axis=0) - dropped, dictionary.dim)
    # A contraction, not a broadcast product + sum: XLA CPU (jaxlib 0.10.2) returned zeros for the
    # latter in float32 under a vmap over trials and over N_T (the float32 test catches it).
    pred = jnp.einsum("at,atn->tn", beta * win.w, win.Y)      # (T, n)
    if prior_readout is not None:
        pred = pred + Psi @ prior_readout
    pred = dictionary.denormalize_state(pred)
    ok = (jnp.arange(U.shape[0]) >= n_t) & (win.m_w > 0) & cur_ok
    P = jnp.where(ok[:, None], pred, jnp.nan)
    dropped = jnp.where(ok, dropped, 0)
    return KernelOnlineResult(
        jnp.concatenate([jnp.full((1, X.shape[1]), jnp.nan, P.dtype), P], axis=0),
        jnp.concatenate([jnp.zeros((1,), rank.dtype), rank]),
        jnp.concatenate([jnp.zeros((1,), dropped.dtype), dropped]))


def kernel_online_predictions(dictionary: Dictionary, X, U, n_t, *, capacity: int, ridge=0.0,
                              prior_readout=None, rcond=None, solver: str = "auto"):
    """One-step online predictions for every step of a trajectory (pure; jit/vmap it).

    Same arguments as :func:`kernel_online_fit`.

    Returns:
      ``(T + 1, n)`` predictions aligned as :func:`koopjax.online.online_predictions`.
    """
    return kernel_online_fit(dictionary, X, U, n_t, capacity=capacity, ridge=ridge,
                             prior_readout=prior_readout, rcond=rcond, solver=solver).predictions
