"""Adaptive online estimators: window fits anchored to a model fitted offline.

A window refit from scratch (paper Alg. 1) has ``N_T ≤ 10`` pairs for ``N = 29`` features, so
directions the window does not excite are decided by the pseudo-inverse tolerance alone.
The estimators here keep a model ``K₀`` (fitted offline, or the previous window's) and move
away from it only as far as the window's data justify. With the window's lifted pairs
``Ψ (M, N)``, normalised targets ``Y (M, n)``, pair weights ``W = diag(w)`` and residuals
``R = Y − ΨK₀``:

* **prior-anchored** (Gaussian prior ``vec K ~ N(K₀, r C₀)`` per column, noise variance ``r``)::

      K = K₀ + (ΨᵀWΨ + Λ₀)⁻¹ ΨᵀW R = K₀ + C₀Ψ_wᵀ (I + Ψ_w C₀ Ψ_wᵀ)⁻¹ R_w,

  ``Λ₀ = C₀⁻¹ = β S_off + λ I``: ``S_off`` is the offline Gram ``ΨᵀWΨ`` (sums, not means),
  ``β ∈ [0, 1]`` the weight kept of the offline evidence (``β = 1`` is the exact Bayesian
  update of the offline posterior; the grasp plant is not the unloaded one, so ``β < 1``) and
  ``λ`` a ridge. ``β = 0`` is the plain ridge toward ``K₀``. One Cholesky factorisation per
  fit, of the ``M × M`` side when ``M < N`` (``Ψ_w = W^½Ψ``) and of the ``N × N`` side otherwise.
* **information-gated**: with ``ΨᵀWΨ = V diag(σ) Vᵀ``, ``K = K₀ + V diag(g) Vᵀ ΨᵀW R`` where
  ``g_i = 1/(σ_i + λ)`` if ``σ_i > τ`` and 0 otherwise. Unexcited directions keep ``K₀``;
  ``λ = 0`` refits the excited subspace exactly. ``τ = 0`` with ``λ > 0`` is the ridge toward
  ``K₀`` (soft gates ``σ/(σ+λ)``). One ``eigh`` per fit, of the smaller of ``ΨᵀWΨ`` and
  ``Ψ_wΨ_wᵀ`` (they share their non-zero eigenvalues: ``V_s = Ψ_wᵀ U_s σ_s^{-½}``).
* **Kalman tracker**: the columns of ``K`` are random walks sharing one covariance ``P (N, N)``;
  at each step only the newest pair ``(ψ, y)`` of the window is used::

      P⁻ = P/ρ + Q,   k = P⁻ψ / (ψᵀP⁻ψ + r),   K ← K + k (yᵀ − ψᵀK),   P = P⁻ − k (P⁻ψ)ᵀ,
      Q = q ((1 − δ) I + δ ψψᵀ/ψᵀψ),

  started from ``K₀`` and ``P = r C₀``; a masked pair (occluded marker, empty slot) is no step,
  and neither is a newest pair already used (a fit repeated on the same window). ``q = 0, ρ = 1`` is recursive least squares (the batch
  prior-anchored fit of every pair seen so far); ``ρ < 1`` is exponential forgetting. ``δ = 1``
  adds process noise only along the measured direction (directional forgetting: directions the
  data never excite do not wind up ``P``).
  ``O(N²)`` per step; it must run on the sequential (``"scan"``) route.

Every hyper-parameter that may vary across a sweep (``β, λ, τ, q, r, ρ``) is an array in the
estimator's parameters; only the structural options (method, anchor, tolerance) are static.
All fits happen in the dictionary's normalised coordinates (:mod:`koopjax.estimators.edmd`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from koopjax import _validation as V
from koopjax.dictionaries.base import Dictionary
from koopjax.errors import ConfigError, DataError, ShapeError
from koopjax.estimators.base import Estimator, Window, make_window
from koopjax.estimators.edmd import (EDMDModel, EDMDOptions, _lift_pairs, check_pairs, fit_edmd,
                                     fit_window, predict)
from koopjax.estimators.linalg import default_rcond

KINDS = ("prior", "gated", "kalman")
ANCHORS = ("prior", "previous")


class GaussianPrior(NamedTuple):
    """A model fitted offline with the evidence behind it (normalised coordinates).

    Attributes:
      readout: ``(N, n)`` offline readout ``K₀``.
      gram: ``(N, N)`` offline Gram ``S_off = Σ_m w_m ψ_m ψ_mᵀ`` (sums over pairs).
      noise: ``()`` mean squared residual of the offline fit per state coordinate (``r``),
        in normalised units squared.
      count: ``()`` number of offline pairs.
    """

    readout: jax.Array
    gram: jax.Array
    noise: jax.Array
    count: jax.Array


def prior_from_window(dictionary: Dictionary, window: Window, options: EDMDOptions = EDMDOptions()) -> GaussianPrior:
    """Fits the offline prior on one (large) window of pairs. Pure and jittable.

    Args:
      dictionary: the dictionary, with the normalisation the online fits will use.
      window: every offline pair as a :class:`Window` (weights 0 mask pairs).
      options: the offline EDMD options (tolerance, ridge toward zero).

    Returns:
      :class:`GaussianPrior`.
    """
    model = fit_window(dictionary, window, options)
    Psi = _lift_pairs(dictionary, window.X, window.U)
    Y = dictionary.normalize_state(window.X_next)
    w = window.weights
    Pw = Psi * jnp.sqrt(w)[:, None]
    res = (Y - Psi @ model.readout) * jnp.sqrt(w)[:, None]
    total = jnp.maximum(jnp.sum(w), jnp.finfo(Psi.dtype).tiny)
    noise = jnp.sum(res ** 2) / (total * Y.shape[1])
    return GaussianPrior(model.readout, Pw.T @ Pw, noise, model.count)


def fit_prior(dictionary: Dictionary, X, U, X_next, *, weights=None, rcond=None, ridge: float = 0.0) -> GaussianPrior:
    """Fits the offline prior on snapshot pairs (host entry point; float64 under x64).

    The readout is exactly :func:`koopjax.estimators.edmd.fit_edmd`'s on the same pairs.

    Args:
      dictionary: the dictionary (with its normalisation) the online fits will use.
      X: ``(M, n)`` states (mm); U: ``(M, m)`` inputs; X_next: ``(M, n)`` successors.
      weights: ``(M,)`` optional pair weights.
      rcond, ridge: the offline fit's pseudo-inverse tolerance and ridge toward zero.

    Returns:
      :class:`GaussianPrior`; pairs with a non-finite entry are masked out.

    Raises:
      ShapeError: inconsistent shapes. DataError: no finite pair.
    """
    check_pairs(dictionary, X, U, X_next, where="fit_prior")
    V.check_fit_options("fit_prior", np.shape(X)[0], weights=weights, ridge=ridge, rcond=rcond)
    window = make_window(X, U, X_next, weights=weights)
    if int(window.count()) == 0:
        raise DataError("fit_prior: every offline snapshot pair has a non-finite entry or zero weight")
    options = EDMDOptions(rcond=rcond, ridge=float(ridge))
    prior = jit_prior_from_window(dictionary, window, options)
    reference = fit_edmd(dictionary, X, U, X_next, weights=weights, rcond=rcond, ridge=ridge)
    return prior._replace(readout=reference.readout)


jit_prior_from_window = jax.jit(prior_from_window, static_argnums=(2,))


def prior_model(dictionary: Dictionary, prior: GaussianPrior) -> EDMDModel:
    """The offline model of a prior as an :class:`EDMDModel` (for ``predict``/``rollout``)."""
    zero = jnp.zeros((), jnp.asarray(prior.readout).dtype)
    return EDMDModel(dictionary, prior.readout, None, jnp.asarray(jnp.linalg.matrix_rank(prior.gram), jnp.int32),
                     jnp.asarray(prior.count, jnp.int32), zero, zero)


class AdaptiveHyper(NamedTuple):
    """Numeric hyper-parameters of an adaptive estimator (``()`` arrays; vmappable).

    Attributes:
      ridge: ``λ``, precision added in every direction (per summed squared feature).
      threshold: ``τ``, excitation below which a direction is not updated (gated).
      process_noise: ``q``, random-walk variance per step of each readout entry (Kalman).
      noise: ``r``, measurement noise variance of a normalised state coordinate (Kalman).
      forgetting: ``ρ ∈ (0, 1]`` (Kalman).
      directional: ``δ ∈ [0, 1]``, share of ``q`` put along the measured direction (Kalman).
    """

    ridge: jax.Array
    threshold: jax.Array
    process_noise: jax.Array
    noise: jax.Array
    forgetting: jax.Array
    directional: jax.Array


class AdaptiveParams(NamedTuple):
    """Parameters of an adaptive estimator.

    Attributes:
      model: the current fit (:class:`EDMDModel`; ``predict`` uses ``model.readout``).
      anchor: ``(N, n)`` the offline readout ``K₀``.
      precision: ``(N, N)`` ``Λ₀ = β S_off + λ I`` (prior-anchored; zeros otherwise).
      covariance: ``(N, N)`` ``C₀ = Λ₀⁻¹`` (prior-anchored), or the Kalman ``P``.
      hyper: :class:`AdaptiveHyper`.
      last: ``(2n + m + 1,)`` the newest pair ``(x, u, x_next)`` the Kalman tracker has used and
        a last entry 1 once there is one (all zeros before the first), so a fit repeated on the
        same window is not a second step. Finite, so a controller's finiteness check of the
        parameters holds.
    """

    model: EDMDModel
    anchor: jax.Array
    precision: jax.Array
    covariance: jax.Array
    hyper: AdaptiveHyper
    last: jax.Array


def _check(name, value, low=0.0, high=None, strict=False):
    v = float(value)
    if not np.isfinite(v) or (v <= low if strict else v < low) or (high is not None and v > high):
        bound = f"{'>' if strict else '>='} {low}" + ("" if high is None else f" and <= {high}")
        raise ConfigError(f"adaptive estimator: {name} must be {bound}; got {value!r}")
    return v


def adaptive_estimator(dictionary: Dictionary, prior: GaussianPrior, kind: str, *, prior_weight: float = 0.0,
                       ridge: float | None = None, threshold: float = 0.0, process_noise: float = 0.0,
                       noise: float | None = None, forgetting: float = 1.0, directional: float = 0.0,
                       anchor: str = "prior",
                       rcond: float | None = None) -> Estimator:
    """An adaptive ACD-EDMD estimator (see the module docstring for the equations).

    Args:
      dictionary: the dictionary the prior was fitted on (same normalisation).
      prior: :class:`GaussianPrior` from :func:`fit_prior`.
      kind: ``"prior"`` (prior-anchored), ``"gated"`` or ``"kalman"``.
      prior_weight: ``β``, fraction of the offline Gram kept as prior precision
        (``"prior"``; also shapes the Kalman's initial covariance).
      ridge: ``λ > 0`` for ``"prior"``/``"kalman"`` (keeps ``Λ₀`` invertible; default 1), ``>= 0``
        for ``"gated"`` (default 0: the excited subspace is refitted exactly).
      threshold: ``τ >= 0`` (gated).
      process_noise: ``q >= 0`` (Kalman).
      noise: ``r > 0`` (Kalman); ``None`` takes the offline residual variance ``prior.noise``.
      forgetting: ``ρ`` in ``(0, 1]`` (Kalman).
      directional: ``δ`` in ``[0, 1]`` (Kalman): ``Q = q((1 − δ)I + δψψᵀ/ψᵀψ)``.
      anchor: ``"prior"`` (move away from ``K₀``) or ``"previous"`` (from the previous
        window's fit; sequential route). Not used by the Kalman tracker (always sequential).
      rcond: relative eigenvalue floor of the gated ``eigh`` (default ``10·N·eps``).

    Returns:
      ``Estimator(init, fit, predict)`` with :class:`AdaptiveParams`. ``fit`` is hashable by
      ``(kind, anchor, rcond)``, so designs differing only in numbers share one compilation.

    Raises:
      ConfigError: an unknown kind/anchor or a hyper-parameter out of range.
      ShapeError: the prior does not match the dictionary.
    """
    if kind not in KINDS:
        raise ConfigError(f"adaptive estimator: kind must be one of {KINDS}; got {kind!r}")
    if anchor not in ANCHORS:
        raise ConfigError(f"adaptive estimator: anchor must be one of {ANCHORS}; got {anchor!r}")
    N, n = dictionary.dim, dictionary.state_dim
    if tuple(np.shape(prior.readout)) != (N, n) or tuple(np.shape(prior.gram)) != (N, N):
        raise ShapeError(f"adaptive estimator: the prior has readout {np.shape(prior.readout)} and gram "
                         f"{np.shape(prior.gram)}; the dictionary needs ({N}, {n}) and ({N}, {N})")
    beta = _check("prior_weight", prior_weight, 0.0, 1.0)
    if ridge is None:
        ridge = 0.0 if kind == "gated" else 1.0
    lam = _check("ridge", ridge, 0.0, strict=kind != "gated")
    tau = _check("threshold", threshold)
    q = _check("process_noise", process_noise)
    rho = _check("forgetting", forgetting, 0.0, 1.0, strict=True)
    delta = _check("directional", directional, 0.0, 1.0)
    if kind == "kalman" and rho < 1 and not jax.config.jax_enable_x64:
        import warnings

        warnings.warn(f"adaptive estimator: a Kalman tracker with forgetting {rho} < 1 in float32 winds its "
                      "covariance up (P/ρ at every step) until the readout diverges: on the real FASTER log, "
                      "ρ = 0.99 gave 26.6 mm² against float64's 1.2e-4, and ρ = 0.9 non-finite predictions. "
                      "Keep ρ = 1 (track with process_noise), or compute in float64", RuntimeWarning, stacklevel=2)
    r = float(np.asarray(prior.noise)) if noise is None else _check("noise", noise, strict=True)
    r = max(r, 1e-12)
    if kind == "gated":
        precision = covariance = np.zeros((N, N))
    else:
        precision = beta * np.asarray(prior.gram, np.float64) + lam * np.eye(N)
        # Λ₀ is SPD (λ > 0); invert once here, in float64, so every fit factorises only its window.
        lam0, vec = np.linalg.eigh(precision)
        covariance = (vec / lam0[None, :]) @ vec.T
        if kind == "kalman":
            covariance = r * covariance
    K0 = np.asarray(prior.readout, np.float64)
    hyper = (lam, tau, q, r, rho, delta)

    def init(window: Window) -> AdaptiveParams:
        dtype = window.X.dtype
        cast = lambda a: jnp.asarray(a, dtype)  # noqa: E731
        model = EDMDModel(jax.tree_util.tree_map(cast, dictionary), cast(K0), None,
                          jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), cast(0.0), cast(0.0))
        last = jnp.zeros((2 * n + window.U.shape[-1] + 1,), dtype)
        return AdaptiveParams(model, cast(K0), cast(precision), cast(covariance),
                              AdaptiveHyper(*(cast(h) for h in hyper)), last)

    return Estimator(init, _AdaptiveFit(kind, anchor, rcond), _adaptive_predict)


def _adaptive_predict(params: AdaptiveParams, x, u):
    return predict(params.model, x, u)


def _weighted(params: AdaptiveParams, window: Window, K0):
    d = params.model.dictionary
    Psi = _lift_pairs(d, window.X, window.U)
    Y = d.normalize_state(window.X_next)
    sw = jnp.sqrt(jnp.maximum(window.weights, 0.0))[:, None]
    return Psi * sw, (Y - Psi @ K0) * sw


def anchored_update(Pw, Rw, covariance, precision):
    """``(ΨᵀWΨ + Λ₀)⁻¹ΨᵀW R`` by one Cholesky factorisation, on the smaller side.

    Args:
      Pw: ``(M, N)`` weighted features ``W^½Ψ``; Rw: ``(M, n)`` weighted residuals ``W^½R``.
      covariance: ``(N, N)`` ``C₀ = Λ₀⁻¹``; precision: ``(N, N)`` ``Λ₀`` (SPD).

    Returns:
      ``(N, n)`` the correction to add to ``K₀``. Pure.
    """
    M, N = Pw.shape
    if M < N:
        CP = covariance @ Pw.T                                           # (N, M)
        S = jnp.eye(M, dtype=Pw.dtype) + Pw @ CP
        return CP @ jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(S), True), Rw)
    S = Pw.T @ Pw + precision
    return jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(S), True), Pw.T @ Rw)


def gated_update(Pw, Rw, threshold, ridge, rcond=None):
    """``V diag(g) Vᵀ ΨᵀW R`` with ``g_i = [σ_i > τ]/(σ_i + λ)``, one ``eigh`` on the smaller side.

    Args:
      Pw: ``(M, N)`` weighted features; Rw: ``(M, n)`` weighted residuals.
      threshold: ``τ``; ridge: ``λ``; rcond: relative floor below which an eigenvalue is
        treated as zero (default ``10·N·eps``, N the feature count).

    Returns:
      ``((N, n) correction, () number of directions updated)``. Pure.
    """
    M, N = Pw.shape
    rcond = default_rcond(Pw.dtype, N) if rcond is None else rcond
    if M < N:
        sigma, U = jnp.linalg.eigh(Pw @ Pw.T)
    else:
        sigma, U = jnp.linalg.eigh(Pw.T @ Pw)
    keep = (sigma > threshold) & (sigma > rcond * jnp.max(sigma)) & (sigma > 0)
    gain = jnp.where(keep, 1.0 / jnp.where(keep, sigma + ridge, 1.0), 0.0)
    if M < N:  # V_s diag(g) V_sᵀ Ψ_wᵀ = Ψ_wᵀ U diag(g) Uᵀ
        delta = Pw.T @ (U @ (gain[:, None] * (U.T @ Rw)))
    else:
        delta = U @ (gain[:, None] * (U.T @ (Pw.T @ Rw)))
    return delta, jnp.sum(keep)


def kalman_step(K, P, psi, y, weight, process_noise, noise, forgetting, directional=0.0):
    """One random-walk Kalman step of the readout (columns share ``P``).

    Args:
      K: ``(N, n)`` readout; P: ``(N, N)`` covariance; psi: ``(N,)`` features; y: ``(n,)``
      normalised target; weight: ``()`` 0 skips the measurement (masked pair).
      process_noise, noise, forgetting, directional: ``q``, ``r``, ``ρ``, ``δ``.

    Returns:
      ``(K, P)`` after the step; a masked pair is no step at all (both unchanged). ``O(N²)``;
      pure.
    """
    N = P.shape[0]
    along = jnp.outer(psi, psi) / jnp.maximum(psi @ psi, jnp.finfo(P.dtype).tiny)
    Q = process_noise * ((1.0 - directional) * jnp.eye(N, dtype=P.dtype) + directional * along)
    Pm = P / forgetting + Q
    Pp = Pm @ psi
    gain = Pp / (psi @ Pp + noise)
    use = weight > 0
    K_new = K + jnp.outer(gain, y - psi @ K)
    P_new = Pm - jnp.outer(gain, Pp)
    P_new = 0.5 * (P_new + P_new.T)  # keep P symmetric in float32
    return jnp.where(use, K_new, K), jnp.where(use, P_new, P)


@dataclasses.dataclass(frozen=True)
class _AdaptiveFit:
    """``fit(params, window)`` of :func:`adaptive_estimator`; hashable by its static options."""

    kind: str
    anchor: str
    rcond: float | None = None

    def __call__(self, params: AdaptiveParams, window: Window) -> AdaptiveParams:
        h = params.hyper
        model = params.model
        if self.kind == "kalman":
            d = model.dictionary
            psi = d.lift(window.X[-1], window.U[-1])
            y = d.normalize_state(window.X_next[-1])
            pair = jnp.concatenate([window.X[-1], window.U[-1], window.X_next[-1]])
            seen = (params.last[-1] > 0) & jnp.all(pair == params.last[:-1])
            fresh = (window.weights[-1] > 0) & ~seen
            K, P = kalman_step(model.readout, params.covariance, psi, y, fresh.astype(psi.dtype),
                               h.process_noise, h.noise, h.forgetting, h.directional)
            count = window.count().astype(jnp.int32)
            model = model._replace(readout=K, count=count, rank=jnp.minimum(count, K.shape[0]).astype(jnp.int32))
            return params._replace(model=model, covariance=P, last=jnp.where(fresh, jnp.append(pair, 1.0).astype(params.last.dtype), params.last))
        K0 = params.anchor if self.anchor == "prior" else model.readout
        Pw, Rw = _weighted(params, window, K0)
        if self.kind == "prior":
            delta = anchored_update(Pw, Rw, params.covariance, params.precision)
            rank = jnp.minimum(window.count(), Pw.shape[1])
        else:
            delta, rank = gated_update(Pw, Rw, h.threshold, h.ridge, self.rcond)
        model = model._replace(readout=K0 + delta, rank=rank.astype(jnp.int32),
                               count=window.count().astype(jnp.int32))
        return params._replace(model=model)


def sequential(kind: str, anchor: str) -> bool:
    """Whether a fit depends on the previous one (then only the ``"scan"`` route is valid)."""
    return kind == "kalman" or anchor == "previous"
