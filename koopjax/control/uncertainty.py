"""A cost on model uncertainty for the shooting MPC: the window fit's leverage.

A window refit (plain, or anchored to an offline model with a ridge ``λ``) knows the input's
effect only along the lifted directions its ``N_T`` pairs excite. Under the Gaussian reading
of the ridge fit (noise variance ``r`` per normalised state coordinate, prior precision ``λ`` per
mean-squared residual, as :func:`koopjax.estimators.linalg.weighted_lstsq`), the one-step
prediction at a lifted point ``ψ = ψ(x, u)`` has variance ``r · h(x, u)`` in every normalised
coordinate, with the *leverage*::

    h(x, u) = ψᵀ (Ψ_wᵀ Ψ_w + λ N_T I)⁻¹ ψ

(``Ψ_w = W^½ Ψ`` the window's weighted lifted pairs; the prior term uses the window length
``N_T`` rather than the pairs present, so a window that is still filling is not counted as a
stronger prior). ``h`` is small along directions the window excites and ``|ψ|² / (λ N_T)`` along
those it does not. The MPC adds ``w · Σ_{i<H} h(x_i, u_i)`` along its nominal rollout
(:func:`koopjax.control.mpc.shooting_mpc`'s ``uncertainty`` term), which pulls the plan
toward inputs the current model has evidence for: ``w = r · Σ_j q_j s_j²`` (``q`` the tracking
weights, ``s`` the state normalisation, mm) makes the added term the expected one-step
tracking cost the model's uncertainty adds (not propagated along the horizon).

Everything here is pure and jittable; the leverage's factorisation happens once per controller
step (:func:`window_leverage`), the MPC only evaluates quadratic forms.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from koopjax.estimators.base import Window

Array = jax.Array


class LeverageAux(NamedTuple):
    """What the MPC's uncertainty term needs at one step (a pytree; rebuilt every step).

    Attributes:
      dictionary: the model's dictionary (its normalisation included).
      inverse: ``(N, N)`` ``(Ψ_wᵀΨ_w + λ N_T I)⁻¹`` of the current window.
    """

    dictionary: Any
    inverse: Array


class ModelUncertainty(NamedTuple):
    """A cost on model uncertainty as two pure functions.

    Attributes:
      aux: ``aux(params, window) -> pytree``, computed once per controller step from the
        estimator's current parameters and the fitting window.
      cost: ``cost(aux, x (n,), u (m,)) -> ()`` the uncertainty of the one-step prediction
        from ``(x, u)``; the MPC weights and sums it along its rollout.
    """

    aux: Callable[[Any, Window], Any]
    cost: Callable[[Any, Array, Array], Array]


def window_leverage(dictionary, window: Window, ridge: float, n_t: int) -> LeverageAux:
    """``(Ψ_wᵀΨ_w + λ N_T I)⁻¹`` of ``window`` lifted by ``dictionary``. Pure.

    Args:
      dictionary: a dictionary with inputs (``lift(x, u)``).
      window: the fitting window (weights 0 mask pairs; masked rows must be finite, as the
        buffer stores them).
      ridge: ``λ > 0``, per mean-squared residual (the fit's).
      n_t: ``N_T``, the window length.

    Returns:
      :class:`LeverageAux`. One Cholesky factorisation of an ``N × N`` SPD matrix.
    """
    Psi = dictionary.lift_batch(window.X, window.U)
    w = jnp.maximum(window.weights, 0.0)
    Psi = jnp.where(w[:, None] > 0, Psi, 0.0) * jnp.sqrt(w)[:, None]
    N = Psi.shape[1]
    A = Psi.T @ Psi + jnp.asarray(ridge * n_t, Psi.dtype) * jnp.eye(N, dtype=Psi.dtype)
    chol = jnp.linalg.cholesky(A)
    inverse = jax.scipy.linalg.cho_solve((chol, True), jnp.eye(N, dtype=Psi.dtype))
    return LeverageAux(dictionary, 0.5 * (inverse + inverse.T))


def leverage(aux: LeverageAux, x: Array, u: Array) -> Array:
    """``h(x, u) = ψᵀ (Ψ_wᵀΨ_w + λ N_T I)⁻¹ ψ`` at one point (dimensionless). Pure."""
    psi = aux.dictionary.lift(x, u)
    return psi @ (aux.inverse.astype(psi.dtype) @ psi)


def leverage_uncertainty(ridge: float, n_t: int) -> ModelUncertainty:
    """The leverage cost of an EDMD-family window fit (see the module docstring).

    Args:
      ridge: ``λ > 0`` of the prior term, per mean-squared residual (for the adaptive refit,
        its pull toward the offline model).
      n_t: ``N_T``.

    Returns:
      :class:`ModelUncertainty` whose ``aux`` reads the dictionary from ``params.model``
      (``EDMDParams`` and ``AdaptiveParams`` both carry it).

    Raises:
      ValueError: ``ridge <= 0`` or ``n_t < 1``.
    """
    if not float(ridge) > 0:
        raise ValueError(f"leverage_uncertainty: ridge must be > 0 (the prior precision), got {ridge}")
    if int(n_t) < 1:
        raise ValueError(f"leverage_uncertainty: n_t must be >= 1, got {n_t}")
    lam, n = float(ridge), int(n_t)

    def aux(params, window: Window) -> LeverageAux:
        return window_leverage(params.model.dictionary, window, lam, n)

    return ModelUncertainty(aux=aux, cost=leverage)
