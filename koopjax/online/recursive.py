"""Recursive least squares for EDMD: rank-one updates, downdates and forgetting.

Both forms track the ridge-regularised normal equations of the pairs seen so far,
``R = Σ_k β^{t-k} ψ_k ψ_kᵀ + β^t δ I`` and ``b = Σ_k β^{t-k} ψ_k y_kᵀ``, with the readout
``W = R⁻¹ b``, at ``O(N²)`` per step instead of a refit.

* **Square-root form** (:class:`SqrtRLSState`, the default of
  :func:`recursive_online_predictions`): an upper-triangular ``F`` with ``Fᵀ F = R`` and
  ``Z = F⁻ᵀ b``, so ``W = F⁻¹ Z``. An update rotates the new row ``[ψᵀ yᵀ]`` into ``[F Z]``
  with Givens rotations (LINPACK ``dchud``); a downdate removes an old row by the
  Saunders–LINPACK method (``dchdd``: solve ``Fᵀ a = ψ``, ``α = √(1 - ‖a‖²)``, then
  rotations that carry ``a`` into ``α``; Golub & Van Loan, *Matrix Computations*, §6.5.4).
  It works with ``√κ(R)``, not ``κ(R)``, so it stays accurate in float32 where the
  covariance form does not.
* **Covariance form** (:class:`RLSState`): ``P = R⁻¹`` and ``W``. Update
  ``P ← (P - Pψψᵀ P / (β + ψᵀPψ)) / β``, ``W ← W + P ψ (yᵀ - ψᵀ W)``; downdate
  ``P ← P + Pψψᵀ P / (1 - ψᵀPψ)``, ``W ← W - P ψ (yᵀ - ψᵀ W)``. The textbook recursion,
  but ``P`` holds ``1/δ`` along every direction the window does not excite, and a sliding
  window's downdates amplify rounding by ``κ(R)``: in float32, on 200 steps of a 29-term
  gripper trajectory with ``N_T = 10`` and ``δ = 1e-6``, its predictions leave the float64
  answer by 3e27 mm, against 0.1 mm for the square-root form (``experiments/bench_recursive.py``).
  Kept as a reference and for float64; it is about 35× faster per step.

With a sliding window the square-root form refactors the window from ``δ I`` and its pairs every
``N_T`` steps, and at any step where a downdate would lose more than half its digits
(``1 - ‖F⁻ᵀψ‖² <= √eps``), so rounding never accumulates past one window (about twice the cost
per step; on the real FASTER log in float32 the downdates alone lost positive definiteness
after ~100 steps). With ``β = 1`` and a window of ``N_T`` pairs either form equals the batch
ridge fit ``weighted_lstsq(..., ridge=δ / N_T)`` (tests check it). Neither calls LAPACK: the
triangular solves and rotations are ``fori_loop`` s over the ``N`` rows.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.errors import ConfigError, DataError, ShapeError

RLS_FORMS = ("sqrt", "covariance")


class RLSState(NamedTuple):
    """Covariance form. Attributes: P ``(N, N)`` inverse information matrix; W ``(N, k)`` readout."""

    P: jax.Array
    W: jax.Array


class SqrtRLSState(NamedTuple):
    """Square-root form of ``R W = b``.

    Attributes:
      F: ``(N, N)`` upper triangular with positive diagonal, ``Fᵀ F = R``.
      Z: ``(N, k)``, ``Fᵀ Z = b`` (so ``W = F⁻¹ Z``).
    """

    F: jax.Array
    Z: jax.Array


# ----------------------------------------------------------------------------- covariance form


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


# ----------------------------------------------------------------------------- square-root form


def sqrt_rls_init(feature_dim: int, target_dim: int, delta: float = 1e-6, dtype=jnp.float64) -> SqrtRLSState:
    """``F = √δ I``, ``Z = 0``: ``R = δ I``, a ridge ``δ`` toward zero."""
    return SqrtRLSState(jnp.sqrt(jnp.asarray(delta, dtype)) * jnp.eye(feature_dim, dtype=dtype),
                        jnp.zeros((feature_dim, target_dim), dtype))


def _givens(a, b):
    """``(c, s, r)`` with ``c a + s b = r = hypot(a, b)``, ``-s a + c b = 0``; ``(1, 0, a)`` at ``b = 0``."""
    r = jnp.hypot(a, b)
    safe = jnp.where(r > 0, r, 1)
    return jnp.where(r > 0, a / safe, 1), jnp.where(r > 0, b / safe, 0), jnp.where(r > 0, r, a)


def _forward_solve(F, v):
    """``a`` with ``Fᵀ a = v`` for upper-triangular ``F (N, N)`` (row loop, no LAPACK)."""
    N = F.shape[0]

    def body(i, a):
        col = jax.lax.dynamic_index_in_dim(F, i, 1, keepdims=False)         # F[:, i]; only rows < i count
        s = jnp.sum(jnp.where(jnp.arange(N) < i, col * a, 0))
        return a.at[i].set((v[i] - s) / col[i])

    return jax.lax.fori_loop(0, N, body, jnp.zeros_like(v))


def sqrt_rls_update(state: SqrtRLSState, psi, y, forgetting: float = 1.0, weight=1.0) -> SqrtRLSState:
    """Adds the pair ``(ψ (N,), y (k,))`` by Givens rotations (``dchud``); ``weight = 0``: unchanged fit.

    ``R ← β R + w ψ ψᵀ``, ``b ← β b + w ψ yᵀ``. ``O(N (N + k))``.
    """
    F, Z = state
    root_w = jnp.sqrt(weight)
    root_b = jnp.sqrt(jnp.asarray(forgetting, F.dtype))
    A = jnp.concatenate([F, Z], axis=1) * root_b                          # (N, N + k)
    row = jnp.concatenate([psi, y]) * root_w                               # (N + k,)

    def body(i, carry):
        A, row = carry
        Ai = A[i]
        c, s, _ = _givens(Ai[i], row[i])
        return A.at[i].set(c * Ai + s * row), (-s * Ai + c * row).at[i].set(0)   # exactly 0 below the diagonal

    A, _ = jax.lax.fori_loop(0, F.shape[0], body, (A, row))
    N = F.shape[0]
    return SqrtRLSState(A[:, :N], A[:, N:])


def sqrt_rls_downdate(state: SqrtRLSState, psi, y, weight=1.0):
    """Removes a pair added earlier (``dchdd``); ``weight`` must match its update.

    ``R ← R - w ψ ψᵀ``, ``b ← b - w ψ yᵀ``. ``O(N (N + k))``.

    Returns:
      ``(state, ok)``: ``ok`` ``()`` bool is False where ``R - w ψ ψᵀ`` is not positive
      definite to working precision (``1 - ‖F⁻ᵀ ψ‖² <= √eps``: at or past that, the downdate
      loses more than half the digits); the state is then returned unchanged.
    """
    F, Z = state
    N = F.shape[0]
    psi = psi * jnp.sqrt(weight)
    y = y * jnp.sqrt(weight)
    a = _forward_solve(F, psi)
    norm2 = jnp.sum(a * a)
    # α² = 1 - ‖a‖² carries the relative rounding eps / α²: below √eps the downdate would keep
    # fewer than half the digits (the leaving pair held nearly all of some direction of R).
    ok = 1 - norm2 > jnp.sqrt(jnp.finfo(F.dtype).eps)
    alpha0 = jnp.sqrt(jnp.where(ok, 1 - norm2, 1))

    def rotate(step, carry):                 # rows i = N-1 .. 0: carry a_i into α, then rotate row i of F
        alpha, c, s, F, xx = carry
        i = N - 1 - step
        ci, si, alpha = _givens(alpha, a[i])
        Fi = F[i]
        return alpha, c.at[i].set(ci), s.at[i].set(si), F.at[i].set(ci * Fi - si * xx), ci * xx + si * Fi

    _, c, s, F_new, _ = jax.lax.fori_loop(0, N, rotate, (alpha0, jnp.ones_like(a), jnp.zeros_like(a), F,
                                                          jnp.zeros_like(F[0])))

    def apply_Z(i, carry):                   # rows i = 0 .. N-1 with the removed targets ζ
        Z, zeta = carry
        zi = (Z[i] - s[i] * zeta) / c[i]
        return Z.at[i].set(zi), c[i] * zeta - s[i] * zi

    Z_new, _ = jax.lax.fori_loop(0, N, apply_Z, (Z, y))
    keep = lambda new, old: jnp.where(ok, new, old)
    return SqrtRLSState(keep(F_new, F), keep(Z_new, Z)), ok


def sqrt_rls_predict(state: SqrtRLSState, psi):
    """``ψ W = (F⁻ᵀ ψ)ᵀ Z``: ``(N,)`` -> ``(k,)``, one triangular solve."""
    return _forward_solve(state.F, psi) @ state.Z


# ----------------------------------------------------------------------------- online predictions


def _check_recursive(dictionary, X, U, window, forgetting, delta, form):
    """Host-side checks of :func:`recursive_online_predictions` (static arguments and shapes)."""
    where = "recursive_online_predictions"
    if form not in RLS_FORMS:
        raise ConfigError(f"{where}: form must be one of {RLS_FORMS}; got {form!r}")
    if np.ndim(X) != 2 or np.shape(X)[1] != dictionary.state_dim:
        raise ShapeError(f"{where}: X must be (T + 1, n) with n = {dictionary.state_dim} (the dictionary's "
                         f"state_dim); got shape {np.shape(X)}")
    T = np.shape(X)[0] - 1
    if np.ndim(U) != 2 or np.shape(U) != (T, dictionary.input_dim):
        raise ShapeError(f"{where}: U must be (T, m) = ({T}, {dictionary.input_dim}), one row less than X; "
                         f"got shape {np.shape(U)}")
    if window is not None:
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)):
            raise ConfigError(f"{where}: window must be an int N_T or None (growing window); got {window!r}")
        if not 1 <= int(window) <= T:
            raise DataError(f"{where}: window N_T = {window} must satisfy 1 <= N_T <= T = {T}")
    try:
        forgetting, delta = float(forgetting), float(delta)
    except TypeError:
        raise ConfigError(f"{where}: forgetting and delta must be numbers; got {forgetting!r}, {delta!r}") from None
    if not 0 < forgetting <= 1:
        raise ConfigError(f"{where}: forgetting must be in (0, 1]; got {forgetting}")
    if window is not None and forgetting != 1:
        raise ConfigError(f"{where}: a sliding window needs forgetting = 1 (a pair leaves the window with the "
                          f"weight it entered); got {forgetting}. Use window=None for forgetting")
    if not (np.isfinite(delta) and delta > 0):
        raise ConfigError(f"{where}: delta (the initial ridge) must be finite and > 0; got {delta}")
    if form == "covariance" and (window is not None or forgetting < 1):
        float32 = jnp.result_type(getattr(X, "dtype", float)) == jnp.float32
        if window is not None and float32:
            warnings.warn(f"{where}: form='covariance' with a sliding window in float32: its downdates amplify "
                          "rounding by the Gram's condition number (experiments/bench_recursive.py: errors up to "
                          "1e27 mm); use form='sqrt' (the default), or float64", RuntimeWarning, stacklevel=3)
        elif window is None and float32:
            warnings.warn(f"{where}: form='covariance' with forgetting {forgetting} < 1 in float32: P/forgetting "
                          "winds the covariance up along directions the data stop exciting (on the real FASTER log, "
                          "forgetting 0.99, delta 1e-6, float32: 637 of 998 predictions non-finite); use "
                          "form='sqrt' (the default), or float64", RuntimeWarning, stacklevel=3)
    if not isinstance(X, jax.core.Tracer) and not isinstance(U, jax.core.Tracer):
        Xh, Uh = np.asarray(X, float), np.asarray(U, float)
        if not np.any(np.all(np.isfinite(Xh[:-1]), -1) & np.all(np.isfinite(Uh), -1) & np.all(np.isfinite(Xh[1:]), -1)):
            raise DataError(f"{where}: no finite (x_t, u_t, x_t+1) pair in the trajectory")


def recursive_online_predictions(dictionary, X, U, window: int | None = None, *,
                                 forgetting: float = 1.0, delta: float = 1e-6, form: str = "sqrt"):
    """Online one-step predictions by RLS instead of a refit per step.

    Args:
      dictionary: an EDMD dictionary (inputs included).
      X: ``(T + 1, n)``; U: ``(T, m)``; NaN pairs are skipped.
      window: sliding window ``N_T`` (int, ``1 <= N_T <= T``; pairs older than ``N_T`` are
        downdated), or ``None`` for a growing window with exponential ``forgetting``.
      forgetting: ``β`` in ``(0, 1]``; must be 1 with a sliding window.
      delta: initial ridge ``δ > 0`` (with a window, the batch equivalent is ``ridge = δ / N_T``).
      form: ``"sqrt"`` (square-root form, accurate in float32) or ``"covariance"`` (the
        textbook ``P`` recursion; float64 only in practice, see the module note).

    Returns:
      ``(T + 1, n)`` predictions aligned as :func:`koopjax.online.online_predictions`
      (NaN for ``t + 1 <= N_T``, or ``t + 1 <= 1`` without a window). Where a square-root
      downdate finds the window's Gram minus the leaving pair not positive definite at working
      precision (a small ``δ`` in float32 against the window's scale), that step refactors the
      window from ``δ I`` and its pairs instead (``O(N_T N²)``, the same answer as the batch
      ridge fit). Pure (``lax.scan``; the checks run on the host on static arguments and shapes).

    Raises:
      ShapeError: ``X`` or ``U`` of the wrong shape. ConfigError / DataError: an argument out
        of its range, or no finite pair (for concrete arrays).
    """
    from koopjax.online.windows import pair_arrays

    _check_recursive(dictionary, X, U, window, forgetting, delta, form)
    X = jnp.asarray(X)
    U = jnp.asarray(U, X.dtype)
    T = U.shape[0]
    cap = 1 if window is None else int(window)
    pairs = pair_arrays(X, U, cap)  # pair j lives at index j + cap
    lift = lambda x, u: dictionary.lift(x, u)
    sqrt_form = form == "sqrt"
    init = sqrt_rls_init if sqrt_form else rls_init
    start = init(dictionary.dim, dictionary.state_dim, delta, X.dtype)

    def _refactor_window(j):
        """``F``, ``Z`` of ``δ I`` plus the window's pairs ``j - N_T + 1 .. j``, from scratch (``O(N_T N²)``)."""
        def add(i, st):
            jj = j - cap + 1 + i
            ok = (jj >= cap) & pairs.valid[jj]
            return sqrt_rls_update(st, lift(pairs.X[jj], pairs.U[jj]), dictionary.normalize_state(pairs.X_next[jj]),
                                   1.0, ok.astype(X.dtype))

        return jax.lax.fori_loop(0, cap, add, sqrt_rls_init(dictionary.dim, dictionary.state_dim, delta, X.dtype))

    def _step(state, t):
        j = t - 1 + cap  # newest pair t - 1
        psi = lift(pairs.X[j], pairs.U[j])
        y = dictionary.normalize_state(pairs.X_next[j])
        weight = pairs.valid[j].astype(X.dtype)
        if window is None:
            state = (sqrt_rls_update if sqrt_form else rls_update)(state, psi, y, forgetting, weight)
        else:
            k = j - cap  # pair t - 1 - N_T leaves the window
            w_old = jnp.where(k >= cap, pairs.valid[jnp.maximum(k, 0)], False).astype(X.dtype)
            k = jnp.maximum(k, 0)
            psi_o = lift(pairs.X[k], pairs.U[k])
            y_o = dictionary.normalize_state(pairs.X_next[k])
            if sqrt_form:
                def _slide(s):
                    s = sqrt_rls_update(s, psi, y, forgetting, weight)
                    s, ok = jax.lax.cond(w_old > 0, lambda s: sqrt_rls_downdate(s, psi_o, y_o),
                                         lambda s: (s, jnp.asarray(True)), s)
                    # R - ψψᵀ not positive definite at working precision (δ below what the dtype
                    # resolves against the window's scale): refactor the window instead.
                    return jax.lax.cond(ok, lambda s: s, lambda s: _refactor_window(j), s)

                # Every N_T steps the window is refactored instead of slid, so rounding from updates
                # and downdates never accumulates over more than one window (twice the cost per step).
                state = jax.lax.cond(t % cap == 0, lambda s: _refactor_window(j), _slide, state)
            else:
                state = rls_update(state, psi, y, forgetting, weight)
                state = jax.lax.cond(w_old > 0, lambda s: rls_downdate(s, psi_o, y_o), lambda s: s, state)
        x_t, u_t = X[t], U[t]
        ok = (t >= cap) & jnp.all(jnp.isfinite(x_t)) & jnp.all(jnp.isfinite(u_t))
        z = lift(jnp.where(jnp.isfinite(x_t), x_t, 0.0), jnp.where(jnp.isfinite(u_t), u_t, 0.0))
        x_hat = dictionary.denormalize_state((sqrt_rls_predict if sqrt_form else rls_predict)(state, z))
        return state, jnp.where(ok, x_hat, jnp.nan)

    # t = 0 has no pair yet; the scan starts at t = 1 with pair 0.
    _, P = jax.lax.scan(_step, start, jnp.arange(1, T))
    nan_rows = jnp.full((2, X.shape[1]), jnp.nan, X.dtype)
    return jnp.concatenate([nan_rows, P], axis=0)
