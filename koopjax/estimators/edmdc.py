"""EDMDc (Korda & Mezić 2018): the lifted linear model ``z+ = A z + B u``, ``x = C z``.

The dictionary lifts the state only (``input_dim == 0``); inputs enter the lifted model
linearly. ``[A B]`` solves ``min Σ ‖Ψ(x_{m+1}) - A Ψ(x_m) - B u_m‖²`` and ``C`` solves
``min Σ ‖x̃_m - C Ψ(x_m)‖²`` (the selection of the raw states when the dictionary holds
them), both with the same tolerance and ridge as EDMD. Rollouts stay in the lifted space,
which is what makes the model usable in a linear MPC.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from koopjax.dictionaries.base import Dictionary
from koopjax.errors import DataError, ShapeError
from koopjax.estimators.base import Estimator, Window, make_window
from koopjax.estimators.edmd import EDMDOptions, _lift_pairs, check_pairs
from koopjax.estimators.linalg import weighted_lstsq


class EDMDcModel(NamedTuple):
    """A fitted lifted linear model (pytree).

    Attributes:
      dictionary: the state-only dictionary.
      A: ``(N, N)`` lifted state matrix.
      B: ``(N, m)`` lifted input matrix (physical input units).
      C: ``(n, N)`` readout to the normalised state.
      rank: ``()`` numerical rank of ``[Ψ(X), U]``.
      count: ``()`` pairs used.
    """

    dictionary: Dictionary
    A: jax.Array
    B: jax.Array
    C: jax.Array
    rank: jax.Array
    count: jax.Array

    def predict_one(self, x, u):
        """One step ``x̂+ = C (A Ψ(x) + B u)`` in physical units."""
        z = self.dictionary.lift(x)
        return self.dictionary.denormalize_state(self.C @ (self.A @ z + self.B @ u))

    def rollout(self, x0, U):
        """Lifted-space rollout: ``z_0 = Ψ(x0)``, ``z_{k+1} = A z_k + B u_k``; ``(T + 1, n)``."""
        def _step(z, u):
            z = self.A @ z + self.B @ u
            return z, z

        x0 = jnp.asarray(x0)
        z0 = self.dictionary.lift(x0)
        _, Z = jax.lax.scan(_step, z0, jnp.asarray(U, z0.dtype))
        X = jax.vmap(lambda z: self.dictionary.denormalize_state(self.C @ z))(Z)
        return jnp.concatenate([x0[None], X], axis=0)


def fit_edmdc_window(dictionary: Dictionary, window: Window, options: EDMDOptions = EDMDOptions()) -> EDMDcModel:
    """Fits EDMDc on a masked window (pure, jittable; ``options`` static)."""
    N = dictionary.dim
    Z = _lift_pairs(dictionary, window.X, None)
    Z_next = _lift_pairs(dictionary, window.X_next, None)
    kw = dict(rcond=options.rcond, ridge=options.ridge, solver=options.solver)
    regressors = jnp.concatenate([Z, window.U.astype(Z.dtype)], axis=1)
    res = weighted_lstsq(regressors, Z_next, window.weights, **kw)
    C = weighted_lstsq(Z, dictionary.normalize_state(window.X), window.weights, **kw).W.T
    return EDMDcModel(dictionary, res.W[:N].T, res.W[N:].T, C, res.rank, res.count)


_fit_jit = jax.jit(fit_edmdc_window, static_argnums=(2,))


def fit_edmdc(dictionary: Dictionary, X, U, X_next, *, weights=None, rcond=None,
              ridge: float = 0.0, solver: str = "auto") -> EDMDcModel:
    """Fits ``z+ = A z + B u``, ``x = C z`` on snapshot pairs.

    Args:
      dictionary: a *state-only* dictionary (``input_dim == 0``), e.g.
        ``rbf_dictionary(centers)`` or ``polynomial_dictionary(n, 2)``.
      X: ``(M, n)``; U: ``(M, m)``; X_next: ``(M, n)``.
      weights, rcond, ridge, solver: as :func:`koopjax.estimators.edmd.fit_edmd`.

    Returns:
      :class:`EDMDcModel`; use :func:`koopjax.predict` / :func:`koopjax.rollout`.
    """
    if dictionary.input_dim:
        raise ShapeError(f"fit_edmdc: the dictionary must lift the state only (input_dim=0); it has "
                         f"input_dim={dictionary.input_dim}. Build it with input_dim=0.")
    check_pairs(dictionary, X, None, X_next)
    if U is None or jnp.ndim(U) != 2 or jnp.shape(U)[0] != jnp.shape(X)[0]:
        raise ShapeError(f"fit_edmdc: U must be (M, m) with M = {jnp.shape(X)[0]}; got {jnp.shape(U) if U is not None else None}")
    window = make_window(X, U, X_next, U, weights)
    if int(window.count()) == 0:
        raise DataError("fit_edmdc: every snapshot pair has a non-finite entry or zero weight")
    return _fit_jit(dictionary, window, EDMDOptions(rcond=rcond, ridge=float(ridge), solver=solver))


def edmdc_estimator(dictionary: Dictionary, *, rcond=None, ridge: float = 0.0,
                    solver: str = "auto") -> Estimator:
    """EDMDc as an :class:`Estimator`; params are an :class:`EDMDcModel`."""
    if dictionary.input_dim:
        raise ShapeError("edmdc_estimator: the dictionary must be state-only (input_dim=0)")
    options = EDMDOptions(rcond=rcond, ridge=float(ridge), solver=solver)
    N, n = dictionary.dim, dictionary.state_dim

    def init(window: Window) -> EDMDcModel:
        dtype = window.X.dtype
        m = window.U.shape[-1]
        d = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), dictionary)
        return EDMDcModel(d, jnp.zeros((N, N), dtype), jnp.zeros((N, m), dtype),
                          jnp.zeros((n, N), dtype), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    return Estimator(init, _EDMDcFit(options), lambda p, x, u: p.predict_one(x, u))


class _EDMDcFit(NamedTuple):
    options: EDMDOptions

    def __call__(self, params: EDMDcModel, window: Window) -> EDMDcModel:
        model = fit_edmdc_window(params.dictionary, window, self.options)
        return model._replace(rank=model.rank.astype(jnp.int32), count=model.count.astype(jnp.int32))
