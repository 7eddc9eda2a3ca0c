"""Discrete-time SINDy with a LASSO solved by fixed-iteration ADMM or FISTA (pure JAX).

Model (paper §V-B, discrete time as in pysindy's ``DiscreteSINDy``)::

    x_{t+1} = Θ(x_t, u_t) Ξ              (target="state", the paper's form)
    x_{t+1} = x_t + Θ(x_t, u_t) Ξ        (target="increment", an option)

with the library ``Θ`` of :mod:`koopjax.models.library` and ``Ξ (p, n)`` found by the LASSO

    min_Ξ  1/(2 Σ_m w_m) Σ_m w_m ||y_m - θ̃_m Ξ̃||² + α ||Ξ̃||₁

on the window's weighted pairs. The ``1/(2M)`` factor is scikit-learn's ``Lasso`` scaling
(``M`` = number of pairs with unit weight), so ``alpha`` here and there mean the same thing.
``θ̃`` are the library features after the chosen standardisation:

* ``"none"``: raw features, every coefficient (the constant's too) penalised. Equals
  ``sklearn.linear_model.Lasso(alpha, fit_intercept=False)`` on ``Θ``, which is what
  pysindy's ``DiscreteSINDy`` does with a wrapped Lasso.
* ``"center"``: features and targets centred by their weighted window means; the intercept
  (the constant's coefficient) is unpenalised. Equals ``Lasso(alpha, fit_intercept=True)``.
* ``"scale"`` (default): centred and divided by the weighted window standard deviation, so
  ``alpha`` penalises every feature alike whatever its units (mm, mm², PWM duty). Equals
  ``StandardScaler`` (population std) followed by ``Lasso(alpha, fit_intercept=True)``.

Well-posedness and float32 vs float64. In the centred modes a library column counts as
informative only when its weighted window standard deviation exceeds
``FEATURE_TOL · max(|mean|, 1)`` (``FEATURE_TOL = 1e-4``, independent of the dtype; the
rounding test of :func:`~koopjax.models._weighted.weighted_moments` also applies). Without
that rule the fit is ill-posed in float64: on the FASTER rig log at ``N_T = 10``, windows where
a variable sits near 0 make ``z²`` and ``1 - cos z`` vary by ~1e-7 of their size; float64
standardised those wiggles to unit variance and extrapolated wildly at the next sample
(0.34× persistence's MSE) while float32 rounded them to constants (0.030×). With the rule
both give 0.0295× (``tests/models/test_sindy.py`` states the tolerance), and the rank and
condition number of the standardised library are reported with every fit
(:class:`SindyParams`). Normalising the library's inputs by the window's statistics
(``normalize="window"``) is also well posed (float32 and float64 agree to 1e-3) but was
measured less accurate on the same windows (0.105× on FASTER, 0.056× vs 0.033× on
gripper-like data at ``N_T = 10``), so the default keeps the paper's library on the given
numbers (``normalize="none"``).

In the centred modes, columns constant over the window (an input held fixed, an occluded
finger, a single pair) carry no information: they are zeroed before the solve and get a zero
coefficient, so constant inputs and tiny windows give finite models. Coefficients are always
returned on the *raw* library, the intercept folded into the constant's row.

Two fixed-iteration LASSO solvers, both in ``lax.scan`` (jittable, vmappable over windows
and over ``alpha``, differentiable), both returning exact zeros off the support:

* ``solver="admm"`` (default, :func:`lasso_admm`): over-relaxed ADMM whose ``X`` step is the
  exact ridge solve ``(AᵀA + ρI)⁻¹``, formed once per window (through the ``C × C`` side
  when the window is shorter than the library), so an iteration is one ``p × p`` product;
* ``solver="fista"`` (:func:`lasso_fista`): FISTA with step ``1/L`` and Nesterov's momentum.
  (Gradient-based adaptive restart was tried and measured slower per iteration and no
  closer to the optimum on gripper-shaped windows.)

A hard threshold (``threshold``, applied to the solver's coefficients, i.e. standardised ones
under ``"scale"``) sparsifies the result further.

Convergence. Windows of ``N_T <= 10`` pairs and ``p = 45`` strongly collinear features
(``z, z², sin z, cos z`` of a coordinate that moves a few millimetres) make the LASSO
under-determined and ill-conditioned, so a fixed iteration count gives an approximate
minimiser. ``experiments/bench_training_time.py`` measures the relative objective gap to a
converged solve on gripper-shaped windows (``alpha = 0.01``, ``N_T = 3 / 5 / 10``, median):
ADMM at its default 60 iterations 4.6e-3 / 3.8e-3 / 4.5e-3, FISTA at 300 iterations
3.1e-3 / 5.3e-3 / 7.1e-3, and scikit-learn's ``Lasso`` at its default ``tol`` (what pysindy
returns) 3.4e-3 / 4.5e-3 / 8.0e-3 — the defaults are chosen to match that accuracy. Run
long, both solvers agree with scikit-learn's coordinate descent to 1e-6 in the coefficients
and exactly on the support, with pysindy's ``DiscreteSINDy`` on the raw library too
(``tests/models``).

``warm_start=True`` starts from the previous window's coefficients instead of zeros (ADMM's
dual from ``-∇f/ρ`` there, so a minimiser is a fixed point). With few iterations that acts as
a pull toward the previous model rather than a faster route to the same optimum: in the
benchmark it helps at ``N_T = 10`` and hurts at ``N_T = 3``, where a column that was nearly
constant in one window (a huge raw coefficient) varies in the next. Off by default.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from koopjax.errors import ConfigError
from koopjax.estimators.base import Estimator, Window
from koopjax.estimators.linalg import default_rcond, spectrum_report
from koopjax.models._weighted import normalized_weights, weighted_moments
from koopjax.models.library import LibrarySpec, library_size, sindy_library

Array = jax.Array

STANDARDIZE_MODES = ("none", "center", "scale")
TARGETS = ("state", "increment")


class SindyParams(NamedTuple):
    """A fitted discrete-time SINDy model.

    Attributes:
      coefficients: ``(p, n)`` coefficients ``Ξ`` on the raw library features.
      count: ``()`` number of pairs the fit used; 0 means no data, and ``predict`` then returns
        ``x`` unchanged rather than a made-up state.
      shift, scale: ``(n + m,)`` normalisation of the library's inputs ``z̃ = (z - shift) / scale``
        (``0`` and ``1`` with ``normalize="none"``).
      condition: ``()`` condition number of the standardised window library's Gram over its
        numerical rank (:func:`library_condition`); 0 for an empty window.
    """

    coefficients: Array
    count: Array
    shift: Array
    scale: Array
    condition: Array


def soft_threshold(V: Array, tau: Array) -> Array:
    """Proximal operator of ``tau * |.|₁``: ``sign(V) max(|V| - tau, 0)`` (exact zeros)."""
    return jnp.sign(V) * jnp.maximum(jnp.abs(V) - tau, 0.0)


def lasso_objective(Theta: Array, Y: Array, wn: Array, Xi: Array, alpha,
                    penalized: Array | None = None) -> Array:
    """LASSO objective ``½ Σ wn_m ||y_m - θ_m Ξ||² + α Σ_{penalised j} |Ξ_j|``.

    Args:
      Theta: ``(C, p)`` features. Y: ``(C, n)`` targets. wn: ``(C,)`` normalised weights.
      Xi: ``(p, n)`` coefficients. alpha: scalar. penalized: ``(p,)`` bool, default all.

    Returns:
      Scalar objective (scikit-learn's ``Lasso`` objective when ``wn = 1/M``).
    """
    R = Y - Theta @ Xi
    pen = jnp.abs(Xi) if penalized is None else jnp.abs(Xi) * penalized[:, None]
    return 0.5 * jnp.sum(wn[:, None] * R * R) + alpha * jnp.sum(pen)


def lasso_fista(Theta: Array, Y: Array, wn: Array, alpha, *, num_iters: int = 300,
                penalized: Array | None = None, init: Array | None = None,
                return_spectrum: bool = False) -> Array:
    """Solves the weighted LASSO of :func:`lasso_objective` by FISTA (Beck & Teboulle).

    Args:
      Theta: ``(C, p)`` features (already standardised as wanted).
      Y: ``(C, n)`` targets; each column is an independent LASSO sharing ``Theta``.
      wn: ``(C,)`` non-negative weights summing to 1 (all 0: zeros, or ``init`` when
        ``alpha = 0``).
      alpha: scalar regularisation ``α >= 0``.
      num_iters: fixed number of FISTA iterations (static).
      penalized: ``(p,)`` bool, which coefficients carry the ``ℓ₁`` penalty (default all).
      init: ``(p, n)`` starting coefficients (default zeros).
      return_spectrum: also return the eigenvalues of the weighted Gram (static).

    Returns:
      ``(p, n)`` coefficients, a proximal iterate (so entries are exactly 0 off the support);
      with ``return_spectrum``, ``(coefficients, eigenvalues (min(C, p),))``.
    """
    C, p = Theta.shape
    n = Y.shape[1]
    dtype = Theta.dtype
    sw = jnp.sqrt(wn)[:, None]
    A = sw * Theta                     # (C, p): the weighted design, Gram matrix AᵀA
    sY = sw * Y
    # λ_max(AᵀA) = λ_max(AAᵀ): take the cheaper side (window capacity is often < p).
    mu = jnp.maximum(jnp.linalg.eigvalsh(A @ A.T if C < p else A.T @ A), 0.0)
    L = jnp.maximum(mu[-1], jnp.finfo(dtype).tiny ** 0.5)
    step = 1.0 / L
    if 2 * C < p:   # short windows: Aᵀ(AV - Y) costs 2Cpn, fewer flops than the Gram form
        grad = lambda V: A.T @ (A @ V - sY)
    else:           # long windows: precompute G = AᵀA (p²n per iteration)
        G, B = A.T @ A, A.T @ sY
        grad = lambda V: G @ V - B
    pen = jnp.ones((p,), dtype) if penalized is None else penalized.astype(dtype)
    tau = (alpha * step) * pen[:, None]
    Xi0 = jnp.zeros((p, n), dtype) if init is None else init.astype(dtype)

    # Nesterov's schedule t_{k+1} = (1 + sqrt(1 + 4 t_k²)) / 2 does not depend on the data:
    # precomputing the momentum factors keeps scalar bookkeeping out of the loop body (on a
    # CPU every tiny op per iteration costs about as much as the products themselves).
    t = np.ones(num_iters + 1)
    for k in range(num_iters):
        t[k + 1] = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t[k] ** 2))
    momentum = jnp.asarray((t[:-1] - 1.0) / t[1:], dtype)

    def _step(carry, beta):
        Xi, V = carry
        Xi_new = soft_threshold(V - step * grad(V), tau)
        return (Xi_new, Xi_new + beta * (Xi_new - Xi)), None

    (Xi, _), _ = jax.lax.scan(_step, (Xi0, Xi0), momentum)
    return (Xi, mu) if return_spectrum else Xi


def lasso_admm(Theta: Array, Y: Array, wn: Array, alpha, *, num_iters: int = 60,
               rho: float = 5e-3, relaxation: float = 1.7, penalized: Array | None = None,
               init: Array | None = None, return_spectrum: bool = False) -> Array:
    """Solves the weighted LASSO of :func:`lasso_objective` by over-relaxed ADMM.

    The splitting ``min f(X) + g(Z)`` s.t. ``X = Z`` (``f`` the weighted squares, ``g`` the
    ``ℓ₁`` term; Boyd et al. 2011, §6.4) with the scaled dual ``Û``::

        X ← (AᵀA + ρI)⁻¹ (Aᵀb + ρ(Z - Û));   X̂ = r X + (1 - r) Z
        Z ← S_{α/ρ}(X̂ + Û);                 Û ← Û + X̂ - Z

    The ``X`` step is an exact ridge solve, so ADMM is far less sensitive than FISTA to the
    collinear, badly scaled library columns: on gripper windows it reaches scikit-learn's
    accuracy (``Lasso`` at its default ``tol``) in about 60 iterations where FISTA needs
    about 300 (``experiments/bench_training_time.py`` prints the study). The ridge inverse
    ``(AᵀA + ρI)⁻¹`` is formed once per window, through the ``C × C`` side (Woodbury) when
    ``C < p``, so an iteration is one ``p × p`` product and a few element-wise operations.
    (Its factorisation depends on ``λ_max`` from ``eigvalsh``: the two LAPACK calls are
    ordered by data, which the thread-pool rule of ``tests/core/test_lapack_hlo.py`` allows;
    forming the inverse from ``eigh``'s eigenvectors instead was tried and rounded
    differently between batched and looped float32 programs by up to 1e-3.)

    Args:
      Theta: ``(C, p)`` features (already standardised as wanted).
      Y: ``(C, n)`` targets; each column is an independent LASSO sharing ``Theta``.
      wn: ``(C,)`` non-negative weights summing to 1 (all 0: the result is zeros, or
        ``init`` when ``alpha = 0``).
      alpha: scalar regularisation ``α >= 0``.
      num_iters: fixed number of ADMM iterations (static).
      rho: penalty parameter relative to ``λ_max(AᵀA)`` (``A`` the weighted design); the
        default was chosen by the convergence study in the benchmark.
      relaxation: over-relaxation ``r`` in ``(0, 2)``; 1 is plain ADMM.
      penalized: ``(p,)`` bool, which coefficients carry the ``ℓ₁`` penalty (default all).
      init: ``(p, n)`` starting coefficients (default zeros). The dual starts at
        ``-∇f(init)/ρ``, so a minimiser given as ``init`` is a fixed point.
      return_spectrum: also return the eigenvalues of the weighted Gram (static).

    Returns:
      ``(p, n)`` coefficients, the ``Z`` iterate (exact zeros off the support); with
      ``return_spectrum``, ``(coefficients, eigenvalues (min(C, p),))``.
    """
    C, p = Theta.shape
    dtype = Theta.dtype
    sw = jnp.sqrt(wn)[:, None]
    A = sw * Theta
    # the Gram matrix on its smaller side: λ_max(AAᵀ) = λ_max(AᵀA). The ridge solve below
    # depends on λ_max, so the two LAPACK calls are ordered by data, never concurrent.
    small = A @ A.T if C < p else A.T @ A
    mu = jnp.maximum(jnp.linalg.eigvalsh(small), 0.0)
    r = jnp.maximum(rho * mu[-1], jnp.finfo(dtype).tiny ** 0.5)
    eye = jnp.eye(p, dtype=dtype)
    if C < p:   # Woodbury: (AᵀA + rI)⁻¹ = (I - Aᵀ (rI + AAᵀ)⁻¹ A) / r, a C × C solve
        M = (eye - A.T @ jnp.linalg.solve(small + r * jnp.eye(C, dtype=dtype), A)) / r
    else:
        M = jnp.linalg.inv(small + r * eye)
    # The iterates are kept transposed, (n, p): the x-step is then one row-major (n, p) @ (p, p)
    # product, measured twice as fast on a CPU as the (p, p) @ (p, n) or factored forms.
    q0 = (sw * Y).T @ A                                    # (Aᵀb)ᵀ, (n, p)
    pen = jnp.ones((p,), dtype) if penalized is None else penalized.astype(dtype)
    tau = (alpha / r) * pen[None, :]
    if init is None:
        Z0 = jnp.zeros_like(q0)
        U0 = jnp.zeros_like(q0)
    else:
        Z0 = init.T.astype(dtype)
        U0 = (q0 - (Z0 @ A.T) @ A) / r                     # -∇f(Z0)/ρ

    def _step(carry, _):
        Z, Uh = carry
        Xk = (q0 + r * (Z - Uh)) @ M                      # M is symmetric
        Xh = relaxation * Xk + (1.0 - relaxation) * Z
        Z_new = soft_threshold(Xh + Uh, tau)
        return (Z_new, Uh + Xh - Z_new), None

    (Z, _), _ = jax.lax.scan(_step, (Z0, U0), None, length=num_iters)
    return (Z.T, mu) if return_spectrum else Z.T


DEFAULT_ITERS = {"admm": 60, "fista": 300}
FEATURE_TOL = 1e-4  # a library column varying by <= FEATURE_TOL · max(|mean|, 1) is constant


def _lasso_solver(where: str, standardize: str, solver: str, num_iters):
    """Validates the static options; returns ``lasso(Theta, Y, wn, alpha, init=)``."""
    if standardize not in STANDARDIZE_MODES:
        raise ConfigError(f"{where}: standardize must be one of {STANDARDIZE_MODES}; "
                          f"got {standardize!r}")
    if solver not in DEFAULT_ITERS:
        raise ConfigError(f"{where}: solver must be one of {tuple(DEFAULT_ITERS)}; "
                          f"got {solver!r}")
    iters = DEFAULT_ITERS[solver] if num_iters is None else int(num_iters)
    if iters < 1:
        raise ConfigError(f"{where}: num_iters must be >= 1; got {num_iters!r}")
    fn = lasso_admm if solver == "admm" else lasso_fista
    return lambda Theta, Y, wn, alpha, init=None: fn(Theta, Y, wn, alpha, num_iters=iters,
                                                     init=init, return_spectrum=True)


def fit_sindy(Theta: Array, Y: Array, weights: Array, *, alpha=1e-3, threshold=0.0,
              standardize: str = "scale", solver: str = "admm", num_iters: int | None = None,
              init: Array | None = None, return_condition: bool = False) -> Array:
    """Fits ``Y ≈ Θ Ξ`` by weighted LASSO on library features (see module docstring).

    Args:
      Theta: ``(C, p)`` library features; column 0 must be the constant ``1`` (as produced
        by :func:`~koopjax.models.library.sindy_library`).
      Y: ``(C, n)`` targets (next states or increments).
      weights: ``(C,)`` non-negative pair weights; 0 drops a row (its data must be finite).
      alpha: LASSO regularisation ``α`` (scikit-learn scaling); a scalar, may be traced
        (``vmap`` over it for a regularisation sweep).
      threshold: hard threshold on the solver's coefficients after the LASSO (0: none);
        may be traced too.
      standardize: ``"none"``, ``"center"`` or ``"scale"`` (static).
      solver: ``"admm"`` (:func:`lasso_admm`, default) or ``"fista"`` (:func:`lasso_fista`).
      num_iters: solver iterations (static); ``None`` gives the solver's default
        (``DEFAULT_ITERS``: 60 for ADMM, 300 for FISTA, about equally accurate).
      init: ``(p, n)`` raw-feature coefficients to start the solver from (e.g. the previous
        window's fit); mapped into the solver's coordinates. Default zeros.
      return_condition: also return the condition number of the (standardised, weighted)
        library's Gram over its numerical rank (static), see :func:`library_condition`.

    Returns:
      ``(p, n)`` coefficients on the raw features (intercept folded into row 0). Finite for
      any finite input, including constant columns and windows with a single pair. With
      ``return_condition``: ``(coefficients, condition ())``.

    Raises:
      ConfigError: on an unknown ``standardize`` or ``solver``.
    """
    lasso = _lasso_solver("fit_sindy", standardize, solver, num_iters)
    dtype = Theta.dtype
    wn = normalized_weights(weights.astype(dtype))
    p = Theta.shape[1]
    if standardize == "none":
        Xi, mu = lasso(Theta, Y, wn, alpha, init=init)
        Xi = jnp.where(jnp.abs(Xi) < threshold, 0.0, Xi)
        return (Xi, library_condition(mu, p)) if return_condition else Xi

    mu_t, sd, varies = weighted_moments(Theta, wn)
    # A column is informative only if it varies by more than FEATURE_TOL of its size: a
    # dtype-independent rule (float64 would otherwise standardise 1e-7 wiggles to unit
    # variance while float32 rounds them away).
    varies = varies & (sd > FEATURE_TOL * jnp.maximum(jnp.abs(mu_t), 1.0))
    varies = varies.at[0].set(False)          # the constant column becomes the intercept
    y_mean = wn @ Y
    scale = jnp.where(varies, sd, 1.0) if standardize == "scale" else jnp.ones((p,), dtype)
    keep = varies.astype(dtype)
    Theta_s = (Theta - mu_t[None, :]) * (keep / scale)[None, :]
    init_s = None if init is None else init * (scale * keep)[:, None]
    Xi_s, mu = lasso(Theta_s, Y - y_mean[None, :], wn, alpha, init=init_s)
    Xi_s = jnp.where(jnp.abs(Xi_s) < threshold, 0.0, Xi_s) * keep[:, None]
    Xi = Xi_s / scale[:, None]
    intercept = y_mean - mu_t @ Xi
    Xi = Xi.at[0].add(intercept)
    return (Xi, library_condition(mu, p)) if return_condition else Xi


def library_condition(mu: Array, p: int) -> Array:
    """Condition number ``μ_1 / μ_r`` of a library Gram over its numerical rank ``r``.

    The rank follows the least-squares rule of :mod:`koopjax.estimators.linalg`
    (``μ_i > 10 · p · eps · μ_1``), so the figure is comparable with EDMD's ``condition``.
    """
    return spectrum_report(mu, default_rcond(mu.dtype, p))[3]


NORMALIZE_MODES = ("none", "window")
VARIABLE_TOL = 1e-6  # a variable whose window std is <= VARIABLE_TOL · max(|mean|, 1) is constant


def window_normalization(Z: Array, weights: Array) -> tuple[Array, Array]:
    """Per-variable shift and scale of the library's inputs from a window's weighted pairs.

    ``z̃ = (z - shift) / scale`` with ``shift`` the weighted window mean and ``scale`` the
    weighted window standard deviation of each variable; a variable that does not vary —
    std ``<= VARIABLE_TOL · max(|mean|, 1)`` in its own units, a threshold independent of
    the dtype and far above float32 rounding — keeps ``scale = 1``, so its library columns
    are constant over the window (and dropped by the standardisation). An empty window gives
    ``shift = 0``, ``scale = 1``.

    Args:
      Z: ``(C, d)`` variables ``[x, u]`` of the window's pairs.
      weights: ``(C,)`` pair weights.

    Returns:
      ``(shift (d,), scale (d,))``. Pure.
    """
    wn = normalized_weights(weights.astype(Z.dtype))
    mean = wn @ Z
    std = jnp.sqrt(jnp.maximum(wn @ (Z - mean[None, :]) ** 2, 0.0))
    varies = std > VARIABLE_TOL * jnp.maximum(jnp.abs(mean), 1.0)
    return mean, jnp.where(varies, std, 1.0)


def _normalized_library(x, u, shift, scale, spec, normalize):
    if normalize == "none":
        return sindy_library(x, u, spec)
    n = x.shape[-1]
    lead = (1,) * (x.ndim - 1)
    return sindy_library((x - shift[:n].reshape(lead + (-1,))) / scale[:n].reshape(lead + (-1,)),
                         (u - shift[n:].reshape(lead + (-1,))) / scale[n:].reshape(lead + (-1,)), spec)


def sindy_estimator(*, alpha=1e-3, threshold=0.0, standardize: str = "scale",
                    target: str = "state", solver: str = "admm", num_iters: int | None = None,
                    warm_start: bool = False, normalize: str = "none",
                    spec: LibrarySpec = LibrarySpec()) -> Estimator:
    """Discrete-time SINDy as an :class:`~koopjax.estimators.base.Estimator`.

    Args:
      alpha: LASSO regularisation (scikit-learn's scaling, see module docstring).
      threshold: hard threshold after the LASSO (solver coordinates); 0 disables it.
      standardize: ``"none"``, ``"center"`` or ``"scale"`` feature standardisation.
      target: ``"state"`` fits ``x_{t+1}`` (paper, pysindy's ``DiscreteSINDy``);
        ``"increment"`` fits ``x_{t+1} - x_t``, which shrinks toward persistence.
      solver: ``"admm"`` (default) or ``"fista"``, see :func:`fit_sindy`.
      num_iters: fixed solver iterations (``None``: the solver's default).
      warm_start: start the solver from the previous window's coefficients (beyond the
        paper; consecutive online windows share all but one pair). With
        ``normalize="window"`` the previous coefficients live on the previous window's
        normalisation, so the start is an approximation (the fit itself is not).
      normalize: ``"none"`` (default) evaluates the library on the numbers given (the
        paper's library); ``"window"`` on the variables normalised by the window's weighted
        mean and standard deviation (:func:`window_normalization`), ``Θ(z̃)``, the shift and
        scale kept in the parameters for prediction (see the module docstring for the
        measured trade-off).
      spec: library options (pairwise products, frequencies).

    Returns:
      ``Estimator(init, fit, predict)`` with :class:`SindyParams`. Without ``warm_start``,
      ``fit`` ignores the previous parameters (every window is a fresh fit, as in the paper).
      Pure; jit it.

    Raises:
      ConfigError: on an unknown ``standardize``, ``target``, ``solver`` or ``normalize``.
    """
    _lasso_solver("sindy_estimator", standardize, solver, num_iters)
    if target not in TARGETS:
        raise ConfigError(f"sindy_estimator: target must be one of {TARGETS}; got {target!r}")
    if normalize not in NORMALIZE_MODES:
        raise ConfigError(f"sindy_estimator: normalize must be one of {NORMALIZE_MODES}; got {normalize!r}")

    def init(window: Window) -> SindyParams:
        n, m = window.X.shape[-1], window.U.shape[-1]
        p = library_size(n, m, spec)
        dtype = window.X.dtype
        return SindyParams(jnp.zeros((p, n), dtype), jnp.zeros((), jnp.int32),
                           jnp.zeros((n + m,), dtype), jnp.ones((n + m,), dtype), jnp.zeros((), dtype))

    def fit(params: SindyParams, window: Window) -> SindyParams:
        dtype = window.X.dtype
        U = window.U.astype(dtype)
        if normalize == "window":
            shift, scale = window_normalization(jnp.concatenate([window.X, U], axis=-1), window.weights)
        else:
            d = window.X.shape[-1] + U.shape[-1]
            shift, scale = jnp.zeros((d,), dtype), jnp.ones((d,), dtype)
        Theta = _normalized_library(window.X, U, shift, scale, spec, normalize)
        Y = window.X_next - window.X if target == "increment" else window.X_next
        init_coef = params.coefficients if warm_start else None
        Xi, condition = fit_sindy(Theta, Y, window.weights, alpha=alpha, threshold=threshold,
                                  standardize=standardize, solver=solver, num_iters=num_iters,
                                  init=init_coef, return_condition=True)
        return SindyParams(Xi, window.count().astype(jnp.int32), shift, scale, condition.astype(dtype))

    def predict(params: SindyParams, x: Array, u: Array) -> Array:
        theta = _normalized_library(x, u.astype(x.dtype), params.shift.astype(x.dtype),
                                    params.scale.astype(x.dtype), spec, normalize)
        out = theta @ params.coefficients
        x_next = x + out if target == "increment" else out
        return jnp.where(params.count > 0, x_next, x)

    return Estimator(init, fit, predict)
