"""Discrete-time SINDy with a LASSO solved by fixed-iteration FISTA (pure JAX).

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

In the centred modes, columns constant over the window (an input held fixed, an occluded
finger, a single pair) carry no information: they are zeroed before the solve and get a zero
coefficient, so constant inputs and tiny windows give finite models. Coefficients are always
returned on the *raw* library, the intercept folded into the constant's row.

The LASSO is solved by FISTA with step ``1/L`` (``L`` the largest eigenvalue of the weighted
feature Gram matrix, computed on the smaller of its two sides) and function-value-free
adaptive restart, for a fixed number of iterations in ``lax.scan``: jittable, vmappable over
windows, differentiable. A hard threshold (``threshold``, applied to the solver's
coefficients, i.e. standardised ones under ``"scale"``) sparsifies the result further.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from koopjax.errors import ConfigError
from koopjax.estimators.base import Estimator, Window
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
    """

    coefficients: Array
    count: Array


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
                penalized: Array | None = None, init: Array | None = None) -> Array:
    """Solves the weighted LASSO of :func:`lasso_objective` by FISTA with adaptive restart.

    Args:
      Theta: ``(C, p)`` features (already standardised as wanted).
      Y: ``(C, n)`` targets; each column is an independent LASSO sharing ``Theta``.
      wn: ``(C,)`` non-negative weights summing to 1 (or all 0: the result is ``init``).
      alpha: scalar regularisation ``α >= 0``.
      num_iters: fixed number of FISTA iterations (static).
      penalized: ``(p,)`` bool, which coefficients carry the ``ℓ₁`` penalty (default all).
      init: ``(p, n)`` starting coefficients (default zeros).

    Returns:
      ``(p, n)`` coefficients, a proximal iterate (so entries are exactly 0 off the support).
    """
    C, p = Theta.shape
    n = Y.shape[1]
    dtype = Theta.dtype
    sw = jnp.sqrt(wn)[:, None]
    A = sw * Theta                     # (C, p): the weighted design, Gram matrix AᵀA
    sY = sw * Y
    # λ_max(AᵀA) = λ_max(AAᵀ): take the cheaper side (window capacity is often < p).
    L = jnp.linalg.eigvalsh(A @ A.T if C < p else A.T @ A)[-1]
    L = jnp.maximum(L, jnp.finfo(dtype).tiny ** 0.5)
    step = 1.0 / L
    if 2 * C < p:   # short windows: Aᵀ(AV - Y) costs 2Cpn, fewer flops than the Gram form
        grad = lambda V: A.T @ (A @ V - sY)
    else:           # long windows: precompute G = AᵀA (p²n per iteration)
        G, B = A.T @ A, A.T @ sY
        grad = lambda V: G @ V - B
    pen = jnp.ones((p,), dtype) if penalized is None else penalized.astype(dtype)
    tau = (alpha * step) * pen[:, None]
    Xi0 = jnp.zeros((p, n), dtype) if init is None else init.astype(dtype)

    def _step(carry, _):
        Xi, V, t = carry
        Xi_new = soft_threshold(V - step * grad(V), tau)
        # gradient-based restart (O'Donoghue & Candès): drop momentum when it points uphill
        restart = jnp.sum((V - Xi_new) * (Xi_new - Xi)) > 0
        t = jnp.where(restart, 1.0, t)
        t_new = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * t * t))
        V_new = Xi_new + ((t - 1.0) / t_new) * (Xi_new - Xi)
        return (Xi_new, V_new, t_new), None

    (Xi, _, _), _ = jax.lax.scan(_step, (Xi0, Xi0, jnp.ones((), dtype)), None,
                                 length=num_iters)
    return Xi


def fit_sindy(Theta: Array, Y: Array, weights: Array, *, alpha=1e-3, threshold=0.0,
              standardize: str = "scale", num_iters: int = 300) -> Array:
    """Fits ``Y ≈ Θ Ξ`` by weighted LASSO on library features (see module docstring).

    Args:
      Theta: ``(C, p)`` library features; column 0 must be the constant ``1`` (as produced
        by :func:`~koopjax.models.library.sindy_library`).
      Y: ``(C, n)`` targets (next states or increments).
      weights: ``(C,)`` non-negative pair weights; 0 drops a row (its data must be finite).
      alpha: LASSO regularisation ``α`` (scikit-learn scaling).
      threshold: hard threshold on the solver's coefficients after the LASSO (0: none).
      standardize: ``"none"``, ``"center"`` or ``"scale"`` (static).
      num_iters: FISTA iterations (static).

    Returns:
      ``(p, n)`` coefficients on the raw features (intercept folded into row 0). Finite for
      any finite input, including constant columns and windows with a single pair.
    """
    if standardize not in STANDARDIZE_MODES:
        raise ConfigError(f"fit_sindy: standardize must be one of {STANDARDIZE_MODES}; "
                          f"got {standardize!r}")
    dtype = Theta.dtype
    wn = normalized_weights(weights.astype(dtype))
    p = Theta.shape[1]
    if standardize == "none":
        Xi = lasso_fista(Theta, Y, wn, alpha, num_iters=num_iters)
        return jnp.where(jnp.abs(Xi) < threshold, 0.0, Xi)

    mu, sd, varies = weighted_moments(Theta, wn)
    varies = varies.at[0].set(False)          # the constant column becomes the intercept
    y_mean = wn @ Y
    scale = jnp.where(varies, sd, 1.0) if standardize == "scale" else jnp.ones((p,), dtype)
    keep = varies.astype(dtype)
    Theta_s = (Theta - mu) * (keep / scale)
    Xi_s = lasso_fista(Theta_s, Y - y_mean, wn, alpha, num_iters=num_iters)
    Xi_s = jnp.where(jnp.abs(Xi_s) < threshold, 0.0, Xi_s) * keep[:, None]
    Xi = Xi_s / scale[:, None]
    intercept = y_mean - mu @ Xi
    return Xi.at[0].add(intercept)


def sindy_estimator(*, alpha=1e-3, threshold=0.0, standardize: str = "scale",
                    target: str = "state", num_iters: int = 300,
                    spec: LibrarySpec = LibrarySpec()) -> Estimator:
    """Discrete-time SINDy as an :class:`~koopjax.estimators.base.Estimator`.

    Args:
      alpha: LASSO regularisation (scikit-learn's scaling, see module docstring).
      threshold: hard threshold after the LASSO (solver coordinates); 0 disables it.
      standardize: ``"none"``, ``"center"`` or ``"scale"`` feature standardisation.
      target: ``"state"`` fits ``x_{t+1}`` (paper, pysindy's ``DiscreteSINDy``);
        ``"increment"`` fits ``x_{t+1} - x_t``, which shrinks toward persistence.
      num_iters: fixed FISTA iterations.
      spec: library options (pairwise products, frequencies).

    Returns:
      ``Estimator(init, fit, predict)`` with :class:`SindyParams`. ``fit`` ignores the
      previous parameters (every window is a fresh fit, as in the paper). Pure; jit it.

    Raises:
      ConfigError: on an unknown ``standardize`` or ``target``.
    """
    if standardize not in STANDARDIZE_MODES:
        raise ConfigError(f"sindy_estimator: standardize must be one of {STANDARDIZE_MODES}; "
                          f"got {standardize!r}")
    if target not in TARGETS:
        raise ConfigError(f"sindy_estimator: target must be one of {TARGETS}; got {target!r}")

    def init(window: Window) -> SindyParams:
        n, m = window.X.shape[-1], window.U.shape[-1]
        p = library_size(n, m, spec)
        return SindyParams(jnp.zeros((p, n), window.X.dtype), jnp.zeros((), jnp.int32))

    def fit(params: SindyParams, window: Window) -> SindyParams:
        del params  # a fresh fit on every window
        Theta = sindy_library(window.X, window.U, spec)
        Y = window.X_next - window.X if target == "increment" else window.X_next
        Xi = fit_sindy(Theta, Y, window.weights, alpha=alpha, threshold=threshold,
                       standardize=standardize, num_iters=num_iters)
        return SindyParams(Xi, window.count().astype(jnp.int32))

    def predict(params: SindyParams, x: Array, u: Array) -> Array:
        theta = sindy_library(x, u, spec)
        out = theta @ params.coefficients
        x_next = x + out if target == "increment" else out
        return jnp.where(params.count > 0, x_next, x)

    return Estimator(init, fit, predict)
