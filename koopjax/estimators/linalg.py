"""Weighted, regularised minimum-norm least squares — the numerical heart of EDMD.

Every estimator here solves, for features ``Ψ (M, N)``, targets ``Y (M, k)``, pair weights
``w (M,)`` (0 masks a pair), ``M_w = Σ w``, a ridge ``λ >= 0`` and a prior ``W_0 (N, k)``::

    W = argmin  (1/M_w) Σ_m w_m ‖Ψ_m W - Y_m‖² + λ ‖W - W_0‖²_F          (minimum norm)

With ``λ = 0`` this is paper eq. 2, ``W = G† A`` with ``G = (1/M_w) Ψ_wᵀ Ψ_w``,
``Ψ_w = diag(√w) Ψ`` and ``A = (1/M_w) Ψ_wᵀ Y_w`` — exactly
``numpy.linalg.pinv(G, rcond=rcond, hermitian=True) @ A`` on the pairs of positive weight.

Tolerance semantics (one rule for every route)
---------------------------------------------
The rank is decided on the eigenvalues ``μ_1 >= μ_2 >= ...`` of the weighted Gram: an
eigen-direction is kept when ``μ_i > rcond · μ_1`` (``numpy.linalg.pinv`` semantics). The
default is :func:`default_rcond` ``= 10 · N · eps(dtype)`` with ``N`` the number of
*features* (columns of ``Ψ``) — never the number of pairs or the buffer capacity, so a masked
window gives the answer of its explicit slice whatever its capacity, rank included. The
relative rule is scale-free, so the primal Gram ``G``, the dual Gram ``S = Ψ_w Ψ_wᵀ``
(same non-zero spectrum times ``M_w``) and the singular values ``σ_i`` of ``Ψ_w / √M_w``
(``μ_i = σ_i²``; kept when ``σ_i² > rcond · σ_1²``) all keep the same directions. Rows of
weight 0 and zero padding contribute exact zero eigenvalues, which are never kept.

With ``λ > 0`` the solve is Tikhonov on the whole spectrum (``1 / (μ_i + λ)``; nothing is
truncated), and ``rank`` still reports the numerical rank of the *data* by the rule above —
except below the precision: eigenvalues under ``eps · μ_1`` (one ulp of the largest; ``eps²``
on the SVD route, whose singular values resolve to ``eps · σ_1``) are rounding noise, and when
``λ`` is not above that floor either (``λ = 1e-8`` in float32, say) those directions are
dropped, as ``λ = 0`` drops them; kept, ``1 / (μ_i + λ)`` amplified the rounding by up to
``1 / λ``. On the FASTER log (rows 1000–3000, float32, ``N_T = 3``, ``λ = 1e-8``) the
per-window LAPACK route's predictions were 9.4e-3 mm² (d) off float64's, whose own MSE is
1.5e-3; with the floor 1.0e-3. A ridge above the floor is Tikhonov everywhere (``λ ≥ 1e-4``
there: identical), and float64 (floor ``2e-16 · μ_1``) is unchanged at any practical ridge.
On the Gram routes float32 cannot resolve such a fit (the floor is not float64's answer);
the SVD route, floor ``eps²``, does (FASTER, ``N_T = 3``–20, ``λ = 1e-8``: within 5e-11 mm² of a
float64 NumPy oracle): use ``solver="svd"``, compute in float64, or raise the ridge.

Routes (static, by shape under ``"auto"``)
------------------------------------------
* ``"primal"``: ``eigh`` of the ``N × N`` Gram ``G``;
* ``"svd"``: SVD of the ``M × N`` matrix ``Ψ_w / √M_w`` itself, which does not square the
  condition number (the route for tall problems in float32, see ``"auto"``);
* ``"dual"``: ``eigh`` of the ``M × M`` kernel side,
  ``W = W_0 + Ψ_wᵀ (S + M_w λ I)† (Y_w - Ψ_w W_0)``, far cheaper when ``M = N_T < N``;
* ``"cholesky"``: the dual route by a Cholesky factorisation, valid only for ``λ > 0``
  (always well posed), the fastest on CPU. It cannot see the spectrum: it reports
  ``rank = min(count, N)``, no discarded energy and an estimate of the condition number
  of the regularised dual system from the factor's diagonal. A ridge under the
  factorisation's precision floor (``M_w λ`` below ``M · eps`` of the largest diagonal entry
  of ``S``) is raised to it: below, the factor of ``S + M_w λ I`` was NaN (FASTER, float32,
  ``λ = 1e-8``: 180 of 3992 predictions NaN at ``N_T = 3``, all at 10 and 20).
* ``"auto"``: ``"dual"`` when ``M < N``; otherwise ``"primal"`` up to ``M <= AUTO_SVD_ROWS``
  rows and ``"svd"`` above. Measured by ``experiments/bench_lstsq_routes.py`` on the FASTER
  rig log (14,890 pairs, polynomial dictionaries of 12 and 30 features normalised from the
  data): at the same tolerance, float32 predictions differ from float64 ones by 2.5e-7 /
  6.9e-7 (relative) on the SVD route and by 1.8e-5 / 5.4e-6 on the primal route, at a
  similar cost — so tall problems take the SVD. Short buffers (online windows of a few
  dozen pairs) keep the cheaper ``eigh`` of the ``N × N`` Gram.

Each fit reports, besides ``W``: the numerical rank, the *discarded energy* (the fraction of
the Gram's trace in eigenvalues not kept) and the condition number ``μ_1 / μ_rank`` of the
kept part of the Gram (``κ(Ψ_w)²`` on the kept subspace).

One factorisation per fit: problems that share the weights (several right-hand sides, or
several design matrices as EDMDc's ``[A B]`` and ``C`` solves) go through
:func:`weighted_lstsq_many`, which stacks them into *one* batched factorisation. Two
independent batched LAPACK calls in one loop body deadlock jaxlib 0.10.x's CPU runtime
(its LAPACK batch splitting blocks pool threads), so no estimator issues more than one.

A window with no valid pair gives ``W_0``.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

SOLVERS = ("auto", "primal", "svd", "dual", "cholesky")
AUTO_SVD_ROWS = 256  # "auto" takes the SVD route above this many rows (when M >= N)


class LstsqResult(NamedTuple):
    """Solution of the weighted least-squares problem.

    Attributes:
      W: ``(N, k)`` coefficients.
      rank: ``()`` int32, eigen-directions of the weighted Gram kept by the tolerance rule
        (the numerical rank of the weighted data; at most ``min(count, N)``).
      count: ``()`` int32, number of pairs with positive weight.
      discarded_energy: ``()`` fraction of the Gram's trace in the discarded eigenvalues
        (0 when nothing is discarded or the window is empty).
      condition: ``()`` ``μ_1 / μ_rank``, the condition number of the kept part of the
        Gram (1 for rank 1, 0 for an empty window).
    """

    W: jax.Array
    rank: jax.Array
    count: jax.Array
    discarded_energy: jax.Array
    condition: jax.Array


def default_rcond(dtype, feature_dim: int) -> float:
    """Relative eigenvalue cut-off of the Gram matrix: ``10 · feature_dim · eps(dtype)``.

    Args:
      dtype: the computation dtype.
      feature_dim: ``N``, the number of features (columns of ``Ψ``) — not the number of pairs.
    """
    return 10.0 * int(feature_dim) * float(jnp.finfo(dtype).eps)


def choose_route(rows: int, features: int, solver: str = "auto") -> str:
    """The route :func:`weighted_lstsq` takes for an ``(rows, features)`` problem (static)."""
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}; got {solver!r}")
    if solver != "auto":
        return solver
    if rows < features:
        return "dual"
    return "svd" if rows > AUTO_SVD_ROWS else "primal"


def spectrum_report(mu, rcond):
    """Kept mask, rank, discarded energy and kept condition number from Gram eigenvalues.

    Args:
      mu: ``(N,)`` eigenvalues of a symmetric PSD Gram (any order; rounding negatives are
        clipped to 0).
      rcond: relative tolerance: ``μ_i`` is kept when ``μ_i > rcond · max μ``.

    Returns:
      ``(keep (N,) bool, rank () int32, discarded_energy (), condition ())`` as in
      :class:`LstsqResult`. Pure.
    """
    mu = jnp.maximum(mu, 0.0)
    top = jnp.max(mu)
    keep = (mu > rcond * top) & (mu > 0)
    rank = jnp.sum(keep).astype(jnp.int32)
    trace = jnp.sum(mu)
    dropped = jnp.sum(jnp.where(keep, 0.0, mu))
    discarded = jnp.where(trace > 0, dropped / jnp.where(trace > 0, trace, 1.0), 0.0)
    low = jnp.min(jnp.where(keep, mu, jnp.inf))
    condition = jnp.where(rank > 0, top / jnp.where(rank > 0, low, 1.0), 0.0)
    return keep, rank, discarded, condition


def _filter(mu, keep, ridge, floor_rcond):
    """Spectral filter: ``1/μ`` on kept directions (λ = 0) or ``1/(μ + λ)`` (λ > 0).

    With ``λ > 0``, a direction whose eigenvalue is below the precision floor
    (``floor_rcond · max μ``, one ulp of the largest: rounding noise, its true value anywhere
    in ``[0, floor]``) is dropped when ``λ`` is not above that floor either: there
    ``1/(μ + λ)`` would amplify the rounding of both ``μ`` and the right-hand side by up to
    ``1/λ``. A ridge above the floor keeps every direction (Tikhonov on the whole spectrum).
    """
    mu = jnp.maximum(mu, 0.0)
    if isinstance(ridge, (int, float)) and ridge == 0:
        return jnp.where(keep, 1.0 / jnp.where(keep, mu, 1.0), 0.0)
    ridge = jnp.asarray(ridge, mu.dtype)
    floor = jnp.asarray(floor_rcond, mu.dtype) * jnp.max(mu)
    denom = mu + ridge
    tikhonov = jnp.where((mu > floor) | (ridge > floor), 1.0 / jnp.where(denom > 0, denom, 1.0), 0.0)
    exact = jnp.where(keep, 1.0 / jnp.where(keep, mu, 1.0), 0.0)
    return jnp.where(ridge > 0, tikhonov, exact)


def _solve_one(Pw, Rw, W0, w, m_w, count, rcond, ridge, route):
    """One problem on pre-weighted data ``Pw = diag(√w) Ψ``, ``Rw = diag(√w)(Y - Ψ W_0)``."""
    M, N = Pw.shape
    dtype = Pw.dtype
    floor = float(jnp.finfo(dtype).eps)   # one ulp of the largest eigenvalue: the ridge's precision floor (_filter)
    if route == "primal":
        G = Pw.T @ Pw / m_w
        mu, V = jnp.linalg.eigh(G)
        keep, rank, discarded, condition = spectrum_report(mu, rcond)
        f = _filter(mu, keep, ridge, floor)
        W = W0 + V @ (f[:, None] * (V.T @ (Pw.T @ Rw / m_w)))
    elif route == "svd":
        scale = jnp.sqrt(m_w)
        Uf, s, Vt = jnp.linalg.svd(Pw / scale, full_matrices=False)
        mu = s * s
        keep, rank, discarded, condition = spectrum_report(mu, rcond)
        f = _filter(mu, keep, ridge, floor * floor) * s   # sigma resolves to eps: mu to eps squared
        W = W0 + Vt.T @ (f[:, None] * (Uf.T @ (Rw / scale)))
    elif route == "dual":
        S = Pw @ Pw.T
        mu, V = jnp.linalg.eigh(S)
        keep, rank, discarded, condition = spectrum_report(mu, rcond)
        f = _filter(mu, keep, m_w * ridge, floor)
        W = W0 + Pw.T @ (V @ (f[:, None] * (V.T @ Rw)))
    elif route == "cholesky":  # needs ridge > 0; masked rows get a unit diagonal so S stays SPD.
        masked = (w <= 0).astype(dtype)
        S = Pw @ Pw.T
        # A shift under the factorisation's rounding (M·eps of the largest diagonal entry) acts
        # as that floor: below it S + shift·I is not positive definite at this precision and the
        # factor is NaN (FASTER, float32, ridge 1e-8: every prediction at N_T = 10 and 20).
        shift = jnp.maximum(m_w * ridge, M * floor * jnp.max(jnp.diagonal(S)))
        S = S + shift * jnp.eye(M, dtype=dtype)
        L = jnp.linalg.cholesky(S + jnp.diag(masked))
        W = W0 + Pw.T @ jax.scipy.linalg.cho_solve((L, True), Rw)
        rank = jnp.minimum(count, N).astype(jnp.int32)
        diag = jnp.abs(jnp.diagonal(L))
        hi = jnp.max(jnp.where(masked == 0, diag, 0.0))
        lo = jnp.min(jnp.where(masked == 0, diag, jnp.inf))
        condition = jnp.where(count > 0, (hi / jnp.where(count > 0, lo, 1.0)) ** 2, 0.0)
        discarded = jnp.zeros((), dtype)
    else:
        raise ValueError(f"solver must be one of {SOLVERS}; got {route!r}")
    rank = jnp.minimum(rank, count).astype(jnp.int32)
    return W, rank, discarded.astype(dtype), condition.astype(dtype)


def _weights(weights, dtype):
    w = jnp.maximum(jnp.asarray(weights, dtype), 0.0)
    count = jnp.sum(w > 0).astype(jnp.int32)
    m_w = jnp.maximum(jnp.sum(w), jnp.finfo(dtype).tiny)
    return w, count, m_w


def weighted_lstsq_many(problems: Sequence[tuple], weights, *, rcond=None, ridge=0.0,
                        solver: str = "auto") -> list[LstsqResult]:
    """Several least-squares problems sharing the pair weights, with ONE factorisation.

    Each problem ``(Psi_i (M, N_i), Y_i (M, k_i), prior_i (N_i, k_i) or None)`` is solved as
    :func:`weighted_lstsq` would solve it alone — same tolerance rule with
    ``default_rcond(dtype, N_i)`` of its own feature count, same ridge — but the design
    matrices are zero-padded to ``max N_i`` columns and stacked, so a single batched
    ``eigh``/``svd`` serves them all. Zero columns add exact zero eigenvalues, which the
    rule never keeps, so padding changes neither ``W`` nor the reported rank.

    Args:
      problems: sequence of ``(Psi, Y, prior)`` triples (equal ``M``).
      weights: ``(M,)`` non-negative pair weights shared by every problem.
      rcond: relative tolerance (``None``: each problem's :func:`default_rcond`).
      ridge: Tikhonov weight ``λ >= 0`` shared by every problem.
      solver: route, chosen once for the padded shape (see :func:`choose_route`).

    Returns:
      A list of :class:`LstsqResult`, one per problem. Pure and jittable.
    """
    problems = [(jnp.asarray(P), jnp.asarray(Y), prior) for P, Y, prior in problems]
    dtype = problems[0][0].dtype
    M = problems[0][0].shape[0]
    n_max = max(P.shape[1] for P, _, _ in problems)
    k_max = max(Y.shape[1] for _, Y, _ in problems)
    route = choose_route(M, n_max, solver)
    w, count, m_w = _weights(weights, dtype)
    sw = jnp.sqrt(w)[:, None]
    Pws, Rws, W0s, rconds = [], [], [], []
    for P, Y, prior in problems:
        N, k = P.shape[1], Y.shape[1]
        W0 = jnp.zeros((N, k), dtype) if prior is None else jnp.asarray(prior, dtype)
        Pw = P.astype(dtype) * sw
        Rw = (Y.astype(dtype) - P.astype(dtype) @ W0) * sw
        Pws.append(jnp.pad(Pw, ((0, 0), (0, n_max - N))))
        Rws.append(jnp.pad(Rw, ((0, 0), (0, k_max - k))))
        W0s.append(jnp.pad(W0, ((0, n_max - N), (0, k_max - k))))
        rconds.append(default_rcond(dtype, N) if rcond is None else rcond)
    if len(problems) == 1:
        outs = [_solve_one(Pws[0], Rws[0], W0s[0], w, m_w, count, rconds[0], ridge, route)]
    else:
        solve = jax.vmap(lambda P, R, W0, rc: _solve_one(P, R, W0, w, m_w, count, rc, ridge, route))
        Ws, ranks, disc, cond = solve(jnp.stack(Pws), jnp.stack(Rws), jnp.stack(W0s),
                                      jnp.asarray(rconds, dtype))
        outs = [(Ws[i], ranks[i], disc[i], cond[i]) for i in range(len(problems))]
    results = []
    for (P, Y, _), (W, rank, disc, cond) in zip(problems, outs):
        results.append(LstsqResult(W[:P.shape[1], :Y.shape[1]], rank, count, disc, cond))
    return results


def weighted_lstsq(Psi, Y, weights, *, rcond=None, ridge=0.0, prior=None,
                   solver: str = "auto") -> LstsqResult:
    """Solves the problem in the module docstring.

    Several right-hand sides sharing ``Psi`` and the weights are one call with the columns
    of ``Y`` (and of ``prior``) concatenated: one factorisation.

    Args:
      Psi: ``(M, N)`` features; rows with weight 0 must be finite (zeros are fine).
      Y: ``(M, k)`` targets.
      weights: ``(M,)`` non-negative pair weights.
      rcond: relative eigenvalue tolerance on the weighted Gram (``None``:
        ``default_rcond(dtype, N)``).
      ridge: Tikhonov weight ``λ`` (per mean-squared residual, as ``G + λ I``).
      prior: ``(N, k)`` model the ridge pulls toward (``None``: zeros).
      solver: ``"auto"``, ``"primal"``, ``"svd"``, ``"dual"`` or ``"cholesky"`` (module
        docstring).

    Returns:
      :class:`LstsqResult`. Pure and jittable; ``solver`` is static.
    """
    return weighted_lstsq_many([(Psi, Y, prior)], weights, rcond=rcond, ridge=ridge, solver=solver)[0]


def rank_loss(rank, count, feature_dim: int) -> bool:
    """Host check: did a fit keep fewer directions than the data can have (``min(count, N)``)?"""
    rank, count = np.asarray(rank), np.asarray(count)
    return bool(np.any(rank < np.minimum(count, int(feature_dim))))
